"""``photonbench report``: tables and plots of an experiment's results, beside the paper's.

Reads ``reports/<name>/results.csv`` (written by ``photonbench bench``; ``--tiny`` reads
``reports/<name>/tiny/results.csv``; or ``--results CSV``) and the experiment's TOML (for its
``[paper]`` numbers and ``[report]`` settings), and writes into ``reports/<name>/`` (or
``--out-dir``) a ``README.md`` and PNG plots (matplotlib, no display needed).
``report --readme`` rewrites the results section of the top-level README.md (between
``<!-- results:begin -->`` and ``<!-- results:end -->``) from every ``reports/*/results.csv``
and ``reports/equal-time/*.csv`` (see :func:`readme_results`).

Report styles (``[report] style``; the default follows the kind):

* ``table``: one row per configuration (strategy / layout / parameters, or the Mitsuba peer),
  the ``metric`` (default ``fps``) for each value of the ``columns`` parameter (e.g.
  ``ray_type``), the paper's value and ``ours/paper`` in their own columns; with
  ``baseline = {...}`` also the slowdown against the row that matches the baseline (and the
  paper's ``slowdown`` where it gives one); a table of every paper/peer number with our best
  configuration and the ratio; the best kd-tree configuration against Warp's BVH; a details
  table (timing spread, counters, every validation column); a grouped bar plot
  ``<metric>.png`` (log axis where the paper's numbers are far below ours).
* ``stages``: traversal / intersection / rest (shading) as a share of their sum, beside the
  paper's ``traversal_pct`` / ``intersection_pct`` / ``rest_pct``; ``stages.png``.
* ``scaling``: FPS against triangles for each configuration, fits ``a / log N`` and
  ``a / log^2 N`` (anchored at the first point as in figure 7, and least squares) with R^2
  (harness.report.fits) over the validated points, the paper's points and its curves;
  ``scaling.png`` (log x; one panel per fit method, each curve over its own data range).
* ``photons``: emit / trace / index / gather / total per scene, photon count and passes,
  FPS and seconds beside the paper's (``fps`` or ``seconds``) and the speed-up;
  ``<experiment>.png`` (stage bars per row with the measured frame time as its own bar).
* ``kernels``: registers, local memory and occupancy of every distinct kernel variant, the
  paper's numbers matched on ``stage``; ``registers.png``.
* ``build``: the ``metric`` (default ``build_ms``) of every builder per scene, the gpu kd-tree
  builder's speed-up over the cpu one and its time over Warp's BVH constructors; the kd-trees'
  SAH cost (and over the cpu builder's), nodes, leaves, depth, references and memory;
  ``build.png`` (time against triangles, log-log, with an N log N guide through each
  builder's smallest scene).

Rules every style follows:

* Validation. A row is *validated* when its ``validated`` is true and it carries the evidence
  of a check (a ``*mismatches``, ``ties``, ``misses_vs_reference`` or ``validation*``
  column); ``validated`` false is *failed* (shown ``(value) ✗``); ``validated`` true without
  any evidence, on a kind that should be checked (rays, mitsuba-rays, photons), is *not
  validated* (``(value) ?``): the measure compared nothing. Kernel rows have nothing to check.
* Ratios (:func:`ratio`, the one place they are made): a ratio is printed as a plain number
  only between validated rows (the paper's numbers count as given). Otherwise it goes into a
  separate column headed ``..., unvalidated``, as ``(0.96) ✗ warp-bvh failed validation``.
* Noise (:func:`within_noise`, the one overlap test): with ``trials = N`` every configuration
  shows the median over its trials and the min–max of the per-trial medians, e.g.
  ``1,433 (1,410–1,450)``; a ratio between two configurations whose ranges overlap is
  printed ``≈ 0.96 (within noise)``: it is not a difference. Old tables without ``trial`` are
  one trial, whose spread is unknown (the report says so).
* Provenance: the README lists the commit(s) of the rows; where the code that produced them
  (:data:`MEASURED_CODE`: engine/ and the measuring code) differs between a commit and the
  working tree (``git diff --name-only COMMIT -- MEASURED_CODE``, plus untracked files there),
  or git does not know the commit, a warning block at the top names the commit and the files,
  and the command prints a one-line warning (``--strict``: refuses, exit 2). With several
  commits the per-row tables get a ``commit`` column. The top-level README's lines carry the
  same warning against HEAD (:func:`stale_clause`).
* Like for like. A rays row's ``median_ms`` (and the fps / mrays_per_s made from it, which
  every ratio uses) is the kernels' GPU time, ``timing`` says how it was taken (cuda-events,
  kernel-history, host-clock), ``wall_*_ms`` the host clock beside it; the details tables show
  both, the headlines say how each side was timed. Mitsuba's rays are compared only on the
  traversal-only ray types (closest, any), never with our frames (which shade), and "our best"
  / "best kd-tree" is never a peer (Warp's BVH, Mitsuba).

Every report also lists the environment (GPU, memory, Warp / Mitsuba / driver versions, git
commit, dates), the rows that failed or lack validation with every validation column, the
rows that failed with their ``error``, the paper's numbers as given, and any images the
results reference (columns whose name contains ``image``, holding .png paths or .exr paths
with a .png beside).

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
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.errors import PhotonbenchError
from harness.report import fits as _fits
from harness.bench import (KINDS, REPORTS_DIR, ROOT, Experiment, default_results_path, list_experiments,
                           load_experiment, read_results)
from engine.imageio import write_atomic_bytes, write_atomic_text

__all__ = ["make_report", "default_report_dir", "config_label", "kernel_stage", "paper_matches", "add_parser",
           "run", "main", "Q", "Ratio", "ratio", "within_noise", "validation_state", "validation_columns",
           "aggregate_trials", "MEASURED_CODE", "measured_code_changes", "provenance", "provenance_lines",
           "stale_clause", "results_commits", "git_cannot_tell", "readme_results",
           "update_readme", "RESULTS_BEGIN", "RESULTS_END"]

THIS_PAPER = "this paper"
MATCH_KEYS = {k for spec in KINDS.values() for k in spec} | {"stage", "kernel"}
TEXT_KEYS = ("work", "label", "structure", "note", "device", "approx")
HIGHER_IS_BETTER = ("fps", "mrays_per_s")
STAGES = (("traversal", "traversal_ms"), ("intersection", "intersection_ms"), ("rest", "shading_ms"))
PHOTON_STAGES = ("eye_ms", "emit_ms", "trace_ms", "index_ms", "gather_ms")
DETAIL_COLUMNS = ("triangles", "rays", "median_ms", "p10_ms", "p90_ms", "mrays_per_s", "wall_median_ms",
                  "wall_mrays_per_s", "timing", "nodes", "leaves", "triangles_tested",
                  "restarts", "overflows", "max_depth", "registers", "local_bytes", "occupancy")
# How a rays row's median_ms was taken (its `timing`; harness/bench/measure.py writes it): the kernels'
# GPU time for us and every peer alike, the host clock beside it as wall_*_ms.
TIMING_WORDS = {"cuda-events": "CUDA events (the kernels' GPU time)",
                "kernel-history": "Dr.Jit's kernel history (its kernels' GPU time)",
                "host-clock": "the host clock from launch to synchronisation (no kernel timer on the CPU)"}
NO_TIMING = "timing method not recorded (older rows: Mitsuba by host clock)"
# Counts: shown as integers even where a missing value made the CSV column float.
INT_COLUMNS = ("triangles", "rays", "shadow_rays", "photons", "passes", "photons_stored", "leaf_parts", "mismatches",
               "shadow_mismatches", "ties", "misses_vs_reference", "overflows", "registers", "local_bytes",
               "shared_bytes", "repeats", "warmup", "width", "height", "seed", "trial", "kd_nodes")
ENV_COLUMNS = ("device_name", "gpu_memory_gb", "warp_version", "mitsuba_version", "driver_version")
# Kinds whose rows must carry the evidence of a check to count as validated.
CHECKED_KINDS = ("rays", "mitsuba-rays", "photons", "build")
VALIDATION_NAMED = ("ties", "misses_vs_reference")
NO_COMMIT = ("", "unknown", "nan", "none")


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


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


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


def _fmt_range(lo: float, hi: float, unit: str = "") -> str:
    def f(x):
        return _fmt(int(x)) if _is_number(x) and float(x).is_integer() and abs(x) >= 1 else _fmt(x)
    a, b = f(lo), f(hi)
    return f"{a}{unit}" if a == b else f"{a}–{b}{unit}"


def _spread(row, col):
    sp = (row.get("_spread") or {}).get(col)
    return sp if sp and not _missing(row.get(col)) else None


def _fmt_spread(row, col) -> str:
    """The value; with several trials, the min–max of the per-trial values after it."""
    s = _fmt(row.get(col))
    sp = _spread(row, col)
    return f"{s} ({_fmt_range(*sp)})" if sp else s


# -- validation ---------------------------------------------------------------------------
def validation_columns(columns) -> list[str]:
    """The columns that say what a validation compared and found: every ``*mismatches``,
    ``ties``, ``misses_vs_reference`` and every ``validation*`` column, in table order."""
    return [c for c in columns if isinstance(c, str)
            and (c.endswith("mismatches") or c in VALIDATION_NAMED or c.startswith("validation"))]


def validation_state(row) -> str:
    """``"ok"`` (validated, or nothing to validate), ``"failed"`` (``validated`` false) or
    ``"unchecked"`` (a kind that must be checked, but the row carries no evidence of a check)."""
    v = row.get("validated")
    if not _missing(v) and str(v).strip().lower() in ("false", "0", "no", "0.0"):
        return "failed"
    if row.get("kind") not in CHECKED_KINDS:
        return "ok"
    ev = row.get("_evidence")
    if ev is None:
        ev = not _missing(v) and any(not _missing(row.get(c)) for c in validation_columns(row))
    return "ok" if ev else "unchecked"


def _valid(row) -> bool:
    return validation_state(row) == "ok"


_STATE_MARK = {"ok": "", "failed": "✗", "unchecked": "?"}
_STATE_WORDS = {"failed": "failed validation", "unchecked": "not validated"}


def _shown(row, col) -> str:
    """A measured value (with its spread over trials); a failed row's in parentheses with a
    cross, a row without validation's with a question mark."""
    s = _fmt_spread(row, col)
    st = validation_state(row)
    return s if st == "ok" or _missing(row.get(col)) else f"({s}) {_STATE_MARK[st]}"


# -- quantities, ratios and noise: the one rule -----------------------------------------
@dataclass(frozen=True)
class Q:
    """A number to compare: its value (a median over trials), the min–max of its per-trial
    values (NaN: not known), its validation state and what to call it in a label."""
    value: float
    lo: float = math.nan
    hi: float = math.nan
    state: str = "ok"
    name: str = "row"

    @property
    def has_spread(self) -> bool:
        return not (math.isnan(self.lo) or math.isnan(self.hi))


def q_of(row, col: str, name: str = "row") -> Q:
    """A row's value of ``col`` as a :class:`Q` (spread and validation from the row)."""
    sp = _spread(row, col) or (math.nan, math.nan)
    return Q(_num(row.get(col)), float(sp[0]), float(sp[1]), validation_state(row), name)


def q_paper(value, name: str = "paper") -> Q:
    """A published number: taken as given (no validation, no spread)."""
    return Q(_num(value), state="ok", name=name)


def q_inverse(q: Q, scale: float = 1.0, name: str | None = None) -> Q:
    """scale / q (e.g. FPS from a frame time), with the spread carried over."""
    inv = (lambda x: scale / x if x and not math.isnan(x) else math.nan)
    return Q(inv(q.value), inv(q.hi), inv(q.lo), q.state, q.name if name is None else name)


def within_noise(a: Q, b: Q) -> bool | None:
    """The overlap test: True when the min–max ranges of two measured quantities overlap (their
    ratio is not a difference), False when they are apart, None when either range is unknown."""
    if not (a.has_spread and b.has_spread):
        return None
    return a.lo <= b.hi and b.lo <= a.hi


@dataclass(frozen=True)
class Ratio:
    """num / den under the report's rules: ``plain()`` is the number only where both sides are
    validated (``≈ x (within noise)`` where their ranges overlap); ``flagged()`` is the number
    with the reason where a side is not, for a separate, labelled column."""
    value: float
    problem: str = ""          # "" or e.g. "warp-bvh failed validation"
    noise: bool | None = None  # within_noise of the two sides

    @property
    def ok(self) -> bool:
        return not self.problem

    def number(self) -> str:
        if math.isnan(self.value):
            return "–"
        s = f"{self.value:.2f}"
        return f"≈ {s} (within noise)" if self.noise else s

    def plain(self) -> str:
        return self.number() if self.ok else "–"

    def flagged(self) -> str:
        if self.ok or math.isnan(self.value):
            return ""
        mark = "✗" if "failed" in self.problem else "?"
        return f"({self.number()}) {mark} {self.problem}"

    def text(self) -> str:
        """For prose: the plain ratio, or the flagged one with its reason."""
        return self.plain() if self.ok else (self.flagged() or "–")

    def times(self) -> str:
        """For prose as a factor: "1.05x", "≈ 1.05x, within noise" or "(1.05x) ✗ <why>"."""
        if math.isnan(self.value):
            return "–"
        s = f"≈ {self.value:.2f}x, within noise" if self.noise else f"{self.value:.2f}x"
        return s if self.ok else f"({s}) {'✗' if 'failed' in self.problem else '?'} {self.problem}"


def ratio(num: Q, den: Q) -> Ratio:
    """The one place a ratio between two numbers of a report is made (see the module doc)."""
    a, b = num.value, den.value
    v = a / b if not (math.isnan(a) or math.isnan(b)) and b != 0 else math.nan
    problems = [f"{q.name} {_STATE_WORDS[q.state]}" for q in (num, den) if q.state != "ok"]
    return Ratio(v, "; ".join(problems), within_noise(num, den))


def _expand_ratios(headers: list, rows: list[list]) -> tuple[list, list[list], bool]:
    """Every column holding Ratio cells shows their plain value; where some cell of it is
    flagged, a column ``<header>, unvalidated`` beside it holds the flagged values."""
    ncol = len(headers)
    has = [any(j < len(r) and isinstance(r[j], Ratio) for r in rows) for j in range(ncol)]
    if not any(has):
        return headers, rows, False
    flagged = [has[j] and any(j < len(r) and isinstance(r[j], Ratio) and r[j].flagged() for r in rows)
               for j in range(ncol)]
    new_h = []
    for j, h in enumerate(headers):
        new_h.append(h)
        if flagged[j]:
            new_h.append(f"{h}, unvalidated")
    new_rows = []
    for r in rows:
        out = []
        for j in range(ncol):
            x = r[j] if j < len(r) else ""
            out.append(x.plain() if isinstance(x, Ratio) else x)
            if flagged[j]:
                out.append(x.flagged() if isinstance(x, Ratio) else "")
        new_rows.append(out)
    return new_h, new_rows, any(flagged)


def _md(headers: list, rows: list[list]) -> list[str]:
    headers, rows, flagged = _expand_ratios(list(headers), [list(r) for r in rows])

    def cell(x):
        s = x if isinstance(x, str) else _fmt(x)
        return s.replace("|", "\\|").replace("\n", " ")
    out = ["| " + " | ".join(cell(h) for h in headers) + " |",
           "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    if flagged:
        out += ["", "*…, unvalidated: a ratio where a side failed validation (✗) or was not validated (?); "
                "given for reference only, not a result.*"]
    return out + [""]


# -- rows ---------------------------------------------------------------------------------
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


def config_label(row, omit: str | None = None, params: bool = True) -> str:
    """``strategy[params] kd[params] / layout[params]`` (+ ``, rows order``, ``, n leaf parts``);
    the Mitsuba peer by name.
    ``omit="layout"`` leaves the layout out (when it is a column of the table); ``params=False``
    leaves out the strategy's parameters."""
    if row.get("kind") == "build":
        return _build_label(row)
    if row.get("kind") == "mitsuba-rays":
        dev = str(row.get("device_name") or row.get("device") or "")
        return "Mitsuba 3 (OptiX)" if "cuda" in dev.lower() or "nvidia" in dev.lower() or "h100" in dev.lower() \
            else "Mitsuba 3 (ray_intersect_preliminary)"
    s = str(row.get("strategy")) if not _missing(row.get("strategy")) else str(row.get("kind", "?"))
    sp = _params_of(row)
    if sp and params:
        s += "[" + ", ".join(f"{k}={v}" for k, v in sp.items()) + "]"
    kp = _params_of(row, "kd_params")
    if kp and params:
        s += " kd[" + ", ".join(f"{k}={v}" for k, v in kp.items()) + "]"
    lay = _params_of(row, "layout_params") if params else {}
    if not _missing(row.get("layout")) and omit != "layout":
        s += f" / {row['layout']}"
        if lay:
            s += "[" + ", ".join(f"{k}={v}" for k, v in lay.items()) + "]"
    elif lay:
        s += " layout[" + ", ".join(f"{k}={v}" for k, v in lay.items()) + "]"
    order = row.get("ray_order")
    if params and not _missing(order) and order not in ("", "tiles"):
        s += f", {order} order"
    lp = _num(row.get("leaf_parts"))
    if not math.isnan(lp) and lp != 1:
        s += f", {int(lp)} leaf parts"
    return s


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


def _int_columns(r: dict) -> dict:
    for k in INT_COLUMNS:
        f = _num(r.get(k))
        if not math.isnan(f) and f.is_integer():
            r[k] = int(f)
    return r


def _records(df) -> list[dict]:
    return [_int_columns(r) for r in df.to_dict("records")]


def _commit(r) -> str:
    c = r.get("git_commit")
    return "unknown" if _missing(c) or str(c).strip().lower() in NO_COMMIT else str(c).strip()


def _trial(r) -> int:
    t = _num(r.get("trial"))
    return 0 if math.isnan(t) else int(t)


def _dedupe(df):
    """The last row of each point and trial (a resumed or repeated run may leave several);
    kernel rows are kept (a point has one row per kernel; _distinct_kernels merges them)."""
    if "point_key" not in df.columns or df.empty:
        return df
    if any(k in df.columns for k in ("kernel", "name")):
        return df
    keys = ["point_key"] + (["trial"] if "trial" in df.columns else [])
    return df.drop_duplicates(subset=keys, keep="last")


def aggregate_trials(rows: list[dict]) -> list[dict]:
    """One row per configuration (point_key) from its trials: numbers are the median over the
    trials with the min–max of the per-trial values in ``_spread``; validation columns keep
    the worst trial; a configuration is validated only if every trial is. Rows without a
    point_key stand alone. ``_trials`` is the number of trials, ``_commits`` their commits."""
    groups: dict = {}
    for i, r in enumerate(rows):
        pk = r.get("point_key")
        key = ("row", i) if _missing(pk) else ("pt", str(pk))
        groups.setdefault(key, []).append(r)
    out = []
    for g in groups.values():
        g = sorted(g, key=_trial)
        states = [validation_state(r) for r in g]
        commits = list(dict.fromkeys(_commit(r) for r in g))
        a = dict(g[-1])
        a["_trials"], a["_spread"], a["_commits"] = len(g), {}, commits
        if len(g) > 1:
            vcols = set(validation_columns(a))
            cols = [c for c in dict.fromkeys(k for r in g for k in r) if not c.startswith("_") and c != "trial"]
            for c in cols:
                vals = [r.get(c) for r in g]
                if not any(_is_number(v) for v in vals):
                    continue
                fin = [float(v) for v in vals if _is_number(v) and not math.isnan(float(v))]
                if not fin:
                    continue
                if c in vcols:
                    a[c] = max(fin)
                    continue
                a[c] = float(np.median(fin))
                if min(fin) < max(fin):
                    a["_spread"][c] = (min(fin), max(fin))
            a["git_commit"] = ", ".join(commits)
        if "failed" in states:
            a["validated"] = False
        a["_evidence"] = all(s != "unchecked" for s in states)
        out.append(_int_columns(a))
    return out


def _kernel_name(r) -> str:
    for k in ("kernel", "name"):
        if not _missing(r.get(k)):
            return str(r[k])
    return "?"


KERNEL_VALUES = ("registers", "local_bytes", "shared_bytes", "occupancy")


def _distinct_kernels(rows: list[dict]) -> list[dict]:
    """Every distinct (configuration, kernel, registers / local / shared / occupancy) row once:
    two variants of one kernel name (e.g. 62 and 56 registers) are both kept; rows that are
    identical merge, ``instances`` counting them (within one point and trial)."""
    seen: dict = {}
    counts: dict = {}
    for r in rows:
        cfg = str(r.get("point_key")) if not _missing(r.get("point_key")) else \
            "|".join(str(r.get(k)) for k in ("strategy", "layout", "scene", "ray_type"))
        vals = tuple(None if _missing(r.get(k)) else (_num(r.get(k)) if _is_number(r.get(k)) else str(r.get(k)))
                     for k in KERNEL_VALUES)
        key = (cfg, _kernel_name(r), vals)
        if key not in seen:
            seen[key] = {**r, "_trials": 1, "_spread": {}, "_commits": [_commit(r)]}
        counts[(key, _trial(r))] = counts.get((key, _trial(r)), 0) + 1
    out = []
    for key, r in seen.items():
        r["instances"] = max(n for (k, _), n in counts.items() if k == key)
        out.append(r)
    return out


def _wall_rates(r: dict) -> dict:
    """A rays row's rates by the host clock (wall_fps, wall_mrays_per_s) from its wall_median_ms,
    as fps and mrays_per_s are from median_ms; per trial, so trials merge them like the others."""
    w, n = _num(r.get("wall_median_ms")), _num(r.get("rays"))
    if r.get("kind") in ("rays", "mitsuba-rays") and w > 0:
        r["wall_fps"] = 1e3 / w
        if n > 0:
            r["wall_mrays_per_s"] = n / w / 1e3
    return r


def _prepare(df) -> tuple[list[dict], list[dict], list[dict]]:
    """(raw rows, failed rows, configurations): the rows of the table, those with an error, and
    the successful ones merged over trials (kernel rows: distinct variants)."""
    rows = [_wall_rates(r) for r in _records(_dedupe(df))]
    failed = [r for r in rows if not _missing(r.get("error"))]
    good = [r for r in rows if _missing(r.get("error"))]
    kern = [r for r in good if not _missing(r.get("kernel")) or not _missing(r.get("name"))]
    other = [r for r in good if _missing(r.get("kernel")) and _missing(r.get("name"))]
    return rows, failed, aggregate_trials(other) + _distinct_kernels(kern)


def _several_commits(ok: list[dict]) -> bool:
    return len({c for r in ok for c in r.get("_commits", [_commit(r)])}) > 1


def _commit_cell(r) -> str:
    return ", ".join(r.get("_commits", [_commit(r)]))


def _savefig(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return write_atomic_bytes(path, buf.getvalue())


def _figure(w, h):
    from matplotlib.figure import Figure
    return Figure(figsize=(w, h), layout="constrained")


def _invalid_legend(states) -> list:
    """Legend entries for the hatching of rows that failed or lack validation."""
    from matplotlib.patches import Patch
    out = []
    if "failed" in states:
        out.append(Patch(facecolor="0.9", edgecolor="0.2", hatch="xxx", label="✗ failed validation"))
    if "unchecked" in states:
        out.append(Patch(facecolor="0.9", edgecolor="0.2", hatch="...", label="? not validated"))
    return out


_HATCH = {"failed": "xxx", "unchecked": "...", "ok": None}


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
                line += [_paper_shown(prow, metric), ratio(q_of(r, metric), q_paper(pval)) if prow else "–"]
            if baseline:
                b = _base_row(ok, baseline, pivot, pv)
                line.append("–" if b is None else _slowdown(r, b, metric, higher))
                if has_paper_sd:
                    line.append(_paper_shown(_paper_value(exp, r, "slowdown")[1], "slowdown"))
        rows.append(line)
    if baseline:
        lines.append("Slowdown: time of the row over time of the baseline row ("
                     + ", ".join(f"{k} = {v}" for k, v in baseline.items()) + "); below 1: faster than it.")
        lines.append("")
    lines += _md(headers, rows)

    # every paper / peer number with our best configuration
    prows = [p for p in exp.paper_results if metric in p]
    ours = [r for r in ok if _is_ours(r)]
    if prows:
        lines += ["### The paper's numbers and its peers, with our best configuration", "",
                  "Our best: the fastest validated kd-tree configuration of our own engine (the peers, Warp's BVH "
                  "and Mitsuba, excluded).", ""]
        keys = [k for k in dict.fromkeys(k for p in prows for k in p) if k in MATCH_KEYS]
        hdr = ["work", "structure", *keys, f"{metric} (theirs)", "our best configuration", f"{metric} (ours)",
               "ours/theirs", "note"]
        body = []
        for p in prows:
            cand = [r for r in ours if paper_matches(p, r) and _valid(r) and not math.isnan(_num(r.get(metric)))]
            best = (max if higher else min)(cand, key=lambda r: _num(r.get(metric))) if cand else None
            rt: Ratio | str = "–"
            if best is not None:
                rt = ratio(q_of(best, metric), q_paper(p[metric])) if higher else \
                    ratio(q_paper(p[metric]), q_of(best, metric))
            body.append([p["work"], p.get("structure", ""), *[p.get(k, "") for k in keys],
                         _paper_shown(p, metric), config_label(best) if best else "–",
                         _shown(best, metric) if best else "–", rt, p.get("note", p.get("label", ""))])
        lines += _md(hdr, body)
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
                  *_md([pivot or "", "best kd-tree configuration", f"{metric} (kd-tree)",
                        f"{metric} (warp-bvh, sah)", "kd-tree / warp-bvh",
                        *([f"{metric} (Mitsuba)", "kd-tree / Mitsuba"] if has_m else [])],
                       [[pv if pivot else "", config_label(k), _shown(k, metric),
                         _shown(b, metric) if b is not None else "–", rb if rb is not None else "–",
                         *([_shown(m, metric) if m is not None else "–", rm if rm is not None else "–"]
                           if has_m else [])]
                        for pv, k, b, m, rb, rm in body])]

    # details
    lines += _details(ok, pivot)

    pngs = []
    if configs:
        pngs.append(_plot_table(exp, ok, out_dir, metric, pivot, pvals, configs, cell, label))
        lines += [f"![{metric}]({metric}.png)", ""]
    return lines, pngs


def _base_row(ok, baseline: dict, pivot, pv):
    for r in ok:
        if (pivot is None or _same(r.get(pivot), pv)) and all(_same(r.get(k), v) for k, v in baseline.items()):
            return r
    return None


def _slowdown(r, b, metric: str, higher: bool):
    """Time of row r over time of the baseline row b (a Ratio; the baseline itself: a string)."""
    if r is b:
        return "1.00 (baseline)"
    if higher:
        return ratio(q_of(b, metric, "baseline"), q_of(r, metric, "row"))
    return ratio(q_of(r, metric, "row"), q_of(b, metric, "baseline"))


PEER_STRATEGIES = ("warp-bvh",)     # strategies of the engine that run a peer's structure (Warp's BVH)
PEER_KINDS = ("mitsuba-rays",)
TRAVERSAL_RAY_TYPES = ("closest", "any")   # traversal only: the work Mitsuba's rays do too (no shading)


def _is_ours(r) -> bool:
    """A row of our own kd-tree engine: never a peer (Warp's BVH, Mitsuba), so "our best" and
    "best kd-tree" are always ours."""
    return r.get("kind") not in PEER_KINDS and str(r.get("strategy")) not in PEER_STRATEGIES


def _same_work(a, b) -> bool:
    """Two rows of rays that traced the same rays: scene, resolution, ray type and ray order."""
    return all(_same(a.get(c), b.get(c)) for c in ("scene", "resolution", "ray_type")) and _order(a) == _order(b)


def _order(r) -> str:
    o = r.get("ray_order")
    return "tiles" if _missing(o) or o == "" else str(o)


def kd_vs_peers(ok: list[dict], metric: str = "fps", pivot: str | None = "ray_type", pvals=None,
                other_peers: list[dict] | None = None):
    """[(pivot value, best validated kd-tree row, Warp BVH (SAH) row or None, Mitsuba row or
    None, Ratio vs the BVH or None, Ratio vs Mitsuba or None)] for each pivot value with a
    validated kd-tree row and at least one peer (a Ratio says if the peer failed validation).
    Mitsuba is compared on the traversal-only ray types alone (identical work there; its
    primary(+shadow) rows time intersection alone, our frames shade too), and every peer only
    with the best kd-tree row's scene, resolution and ray type, whatever the pivot.
    ``other_peers``: Mitsuba rows of other experiments (same rays, same commit): where one of
    them is faster, it is the peer (the conservative choice; its ``_experiment`` says where).
    Ratios are ours over theirs (above 1: the kd-tree is faster) for rates and times alike."""
    higher = metric in HIGHER_IS_BETTER
    def default_order(r):  # peers and kd-tree on the same ray order (the experiment's default)
        return _order(r) == "tiles"
    ours = [r for r in ok if r.get("kind") == "rays" and default_order(r)]
    kd = [r for r in ours if _is_ours(r) and _valid(r) and not math.isnan(_num(r.get(metric)))]
    bvh = [r for r in ours if r.get("strategy") == "warp-bvh" and _params_of(r).get("builder", "sah") == "sah"]
    def traversal_only(r):
        return r.get("kind") == "mitsuba-rays" and default_order(r) and str(r.get("ray_type")) in TRAVERSAL_RAY_TYPES
    mit = [r for r in ok if traversal_only(r)]
    commits = {_commit(r) for r in kd}
    mit += [r for r in (other_peers or []) if traversal_only(r) and _valid(r) and _commit(r) in commits]
    if pvals is None:
        pvals = list(dict.fromkeys(r.get(pivot) for r in ours)) if pivot else [None]

    def vs(best, peer, name):
        if peer is None:
            return None
        return ratio(q_of(best, metric, "kd-tree"), q_of(peer, metric, name)) if higher else \
            ratio(q_of(peer, metric, name), q_of(best, metric, "kd-tree"))
    out = []
    for pv in pvals:
        k = [r for r in kd if pivot is None or _same(r.get(pivot), pv)]
        b = [r for r in bvh if pivot is None or _same(r.get(pivot), pv)]
        m = [r for r in mit if pivot is None or _same(r.get(pivot), pv)]
        if not k:
            continue
        best = (max if higher else min)(k, key=lambda r: _num(r.get(metric)))
        b = [r for r in b if _same_work(r, best)]
        m = [r for r in m if _same_work(r, best)]
        if not (b or m):
            continue
        b0 = b[0] if b else None
        m0 = (max if higher else min)(m, key=lambda r: _num(r.get(metric))) if m else None
        out.append((pv, best, b0, m0, vs(best, b0, "warp-bvh"), vs(best, m0, "Mitsuba")))
    return out


def _state_cell(r) -> str:
    st = validation_state(r)
    return {"ok": "yes", "failed": "✗ no", "unchecked": "? not checked"}[st]


def _details(ok: list[dict], pivot: str | None) -> list[str]:
    vcols = validation_columns(dict.fromkeys(k for r in ok for k in r))
    cols = [c for c in DETAIL_COLUMNS if any(not _missing(r.get(c)) for r in ok)]
    cols += [c for c in vcols if any(not _missing(r.get(c)) for r in ok)]
    trials = any(r.get("_trials", 1) > 1 for r in ok)
    commits = _several_commits(ok)
    hdr = ["configuration", *([pivot] if pivot else []), *cols, "validated", *(["trials"] if trials else []),
           *(["commit"] if commits else [])]
    body = []
    for r in ok:
        body.append([config_label(r), *([r.get(pivot)] if pivot else []),
                     *[_fmt_spread(r, c) for c in cols], _state_cell(r),
                     *([r.get("_trials", 1)] if trials else []), *([_commit_cell(r)] if commits else [])])
    return ["### Details", ""] + _md(hdr, body)


def _plot_table(exp, ok, out_dir, metric, pivot, pvals, configs, cell, label) -> Path:
    from matplotlib.lines import Line2D
    fig = _figure(9, 1.6 + 0.32 * len(configs) * max(1, len(pvals)))
    ax = fig.subplots()
    h = 0.8 / max(1, len(pvals))
    colors = [f"C{i}" for i in range(len(pvals))]
    states, handles, paper_all, ours_all = set(), [], [], []
    for j, pv in enumerate(pvals):
        ys, vals, errs, hatch = [], [], [[], []], []
        for i, c in enumerate(configs):
            r = cell.get((c, pv))
            ys.append(i + (j - (len(pvals) - 1) / 2) * h)
            v = _num(r.get(metric)) if r is not None else math.nan
            vals.append(v)
            sp = _spread(r, metric) if r is not None else None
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
            if _HATCH[st]:
                b.set_hatch(_HATCH[st])
                b.set_edgecolor("0.15")
        pv_rows = [r for r in ok if pivot is None or _same(r.get(pivot), pv)]
        paper_vals = sorted({_num(p[metric]) for r in pv_rows for p in exp.paper_results
                             if p.get("work") == THIS_PAPER and metric in p and paper_matches(p, r)})
        for v in paper_vals:
            paper_all.append(v)
            ax.axvline(v, color=colors[j], ls="--", lw=1.3)
            ax.annotate(f"paper {_fmt(v)}" + (f" ({pv})" if pivot else ""), xy=(v, 1.0),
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
    handles += _invalid_legend(states)
    if any(_spread(r, metric) for r in ok):
        handles.append(Line2D([], [], color="k", lw=0.8, marker="|", label="min–max over trials"))
    fig.legend(handles=handles, fontsize=8, loc="outside upper center", ncols=min(4, len(handles)))
    return _savefig(fig, out_dir / f"{metric}.png")


def _style_stages(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    lines: list[str] = ["Share of traversal, intersection and the rest (shading) in their sum.", ""]
    commits = _several_commits(ok)
    hdr = ["scene", "triangles", "configuration", "ray type"]
    for name, _ in STAGES:
        hdr += [f"{name} ms", f"{name} %", "paper %", "ours/paper"]
    hdr += ["validated"] + (["commit"] if commits else [])
    body, bars, labels = [], [], []
    for r in ok:
        ms = [_num(r.get(c)) for _, c in STAGES]
        total = sum(ms)
        line = [r.get("scene"), r.get("triangles"), config_label(r), r.get("ray_type")]
        if math.isnan(total) or total <= 0:
            line += ["–"] * (4 * len(STAGES))
        else:
            pct = [100 * m / total for m in ms]
            for (name, c), p in zip(STAGES, pct):
                pv, prow = _paper_value(exp, r, f"{name}_pct")
                line += [_fmt_spread(r, c), _shown({**r, "_spread": {}, "p": p}, "p"),
                         _paper_shown(prow, f"{name}_pct"),
                         ratio(Q(p, state=validation_state(r)), q_paper(pv)) if prow else "–"]
            bars.append(pct)
            labels.append(f"{r.get('scene')} · {r.get('ray_type')} (ours)"
                          + ("" if _valid(r) else f" {_STATE_MARK[validation_state(r)]}"))
        body.append(line + [_state_cell(r)] + ([_commit_cell(r)] if commits else []))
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


def scaling_series(ok: list[dict], metric: str = "fps") -> dict[str, list[dict]]:
    """Rows with a triangle count and the metric, by configuration, in order of size."""
    series: dict[str, list[dict]] = {}
    for r in ok:
        if not math.isnan(_num(r.get("triangles"))) and not math.isnan(_num(r.get(metric))):
            series.setdefault(config_label(r), []).append(r)
    for s in series.values():
        s.sort(key=lambda r: _num(r["triangles"]))
    return series


def _style_scaling(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    metric = exp.report.get("metric", "fps")
    lines: list[str] = []
    series = scaling_series(ok, metric)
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
            line += [_shown(r, metric) if r else "–",
                     ratio(q_of(r, metric), q_paper(prow[metric])) if (r and prow) else "–"]
        body.append(line)
    lines += [f"{metric} against scene size (paper values read off figure 7 are marked ~).", ""]
    lines += _md(hdr, body)

    # fits, over the validated points only
    fit_rows, curves = [], {}
    paper_xy = []
    for p in paper_pts:
        tri = _num(p.get("triangles"))
        if math.isnan(tri):
            tri = next((t for s, t in scenes if _same(s, p.get("scene"))), math.nan)
        if not math.isnan(tri):
            paper_xy.append((tri, _num(p[metric])))
    paper_xy.sort()
    sets = []
    for c, rs in series.items():
        good = [r for r in rs if _valid(r)]
        sets.append((c, [_num(r["triangles"]) for r in good], [_num(r[metric]) for r in good], len(rs) - len(good)))
    if paper_xy:
        sets.append(("paper (figure 7, read off)", [x for x, _ in paper_xy], [y for _, y in paper_xy], 0))
    for c, n, y, dropped in sets:
        note = f"{dropped} unvalidated point(s) left out" if dropped else ""
        try:
            fs = _fits.fit_all(n, y)
        except ValueError as e:
            fit_rows.append([c, len(n)] + ["–"] * 8 + ["; ".join(x for x in (note, str(e)) if x)])
            continue
        curves[c] = fs
        fit_rows.append([c, len(n)] + [x for f in fs for x in (f.a, f.r2)] + [note])
    if fit_rows:
        hdr = ["configuration", "points"]
        for p in _fits.POWERS:
            for m in _fits.METHODS:
                curve = "1/log N" if p == 1 else "1/log² N"
                hdr += [f"a, {curve} {m}", f"R², {curve} {m}"]
        lines += ["### Fits FPS(N) = a / ln(N)^p", "",
                  "anchored: a = FPS₁ · ln(N₁)^p from the smallest scene (the paper's figure 7); "
                  "lsq: a by least squares. Only validated points are fitted. "
                  "R² is undefined (–) with fewer than two distinct values.", ""]
        lines += _md(hdr + ["note"], fit_rows)

    pngs = []
    if series or paper_xy:
        pngs.append(_plot_scaling(exp, metric, series, sets, curves, out_dir))
        lines += ["![scaling](scaling.png)", ""]
    return lines, pngs


def _plot_scaling(exp, metric, series, sets, curves, out_dir: Path) -> Path:
    from matplotlib.lines import Line2D
    fig = _figure(11, 5)
    axes = fig.subplots(1, 2, sharey=True)
    titles = {"anchored": "fits anchored at the first point (figure 7)", "lsq": "least-squares fits"}
    states = set()
    for ax, method in zip(axes, _fits.METHODS):
        for i, (c, n, y, _) in enumerate(sets):
            is_paper = c.startswith("paper")
            col = "k" if is_paper else f"C{i}"
            ax.plot(n, y, "*" if is_paper else "o", color=col, label=c, ms=9 if is_paper else 5)
            if not is_paper:  # points that failed or lack validation: hollow, not fitted
                bad = [r for r in series.get(c, []) if not _valid(r)]
                states |= {validation_state(r) for r in bad}
                if bad:
                    ax.plot([_num(r["triangles"]) for r in bad], [_num(r[metric]) for r in bad], "o", mfc="none",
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
    return _savefig(fig, out_dir / "scaling.png")


def _photon_frame(r) -> tuple[Q, Q]:
    """(frame time in ms, FPS) of a photons row as quantities (spread over trials)."""
    t = q_of(r, "total_ms")
    return t, q_inverse(t, 1000.0)


def _style_photons(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    lines: list[str] = ["Times are for the whole frame (every pass), until the image is in GPU memory; "
                        "readback_ms (copying it to the host) is beside it, not in it. "
                        "speed-up = the paper's time over ours.", ""]
    stages = [c for c in PHOTON_STAGES if any(not _missing(r.get(c)) for r in ok)]
    varying = [c for c in ("strategy", "layout", "photon_index", "cell_factor", "cut_factor", "estimator")
               if len({str(_photon_value(r, c)) for r in ok if not _missing(_photon_value(r, c))}) > 1]
    extra = varying + [c for c in ("photons_stored", "radius") if any(not _missing(r.get(c)) for r in ok)]
    after = [c for c in ("readback_ms",) if any(not _missing(r.get(c)) for r in ok)]
    commits = _several_commits(ok)
    hdr = ["scene", "photons", "passes", "photon groups", *extra, *stages, "total_ms", "FPS", "s", *after,
           "paper", "speed-up", "paper's scene", "validated", *(["commit"] if commits else [])]
    body = []
    for r in ok:
        total, fps = _photon_frame(r)
        pf, prf = _paper_value(exp, r, "fps")
        ps, prs = _paper_value(exp, r, "seconds")
        if prf is not None:
            paper, speed, label = f"{_paper_shown(prf, 'fps')} FPS", ratio(fps, q_paper(pf)), prf.get("label", "")
        elif prs is not None:
            secs = Q(total.value / 1000.0, total.lo / 1000.0, total.hi / 1000.0, total.state)
            paper, speed, label = f"{_paper_shown(prs, 'seconds')} s", ratio(q_paper(ps), secs), prs.get("label", "")
        else:
            paper, speed, label = "–", "–", ""
        fr = {**r, "FPS": fps.value, "_spread": {**r.get("_spread", {}),
                                                 **({"FPS": (fps.lo, fps.hi)} if fps.has_spread else {})}}
        body.append([r.get("scene"), r.get("photons"), r.get("passes"), r.get("photon_groups"),
                     *[_photon_value(r, c) for c in extra], *[_fmt_spread(r, c) for c in stages], _shown(r, "total_ms"),
                     _shown(fr, "FPS"), total.value / 1000.0, *[_fmt_spread(r, c) for c in after], paper, speed,
                     label, _state_cell(r), *([_commit_cell(r)] if commits else [])])
    lines += _md(hdr, body)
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
                  if len({str(r.get(c)) for r in ok if not _missing(r.get(c))}) > 1] + varying
    fig = _figure(9.5, 1.4 + sum(0.5 * n + 0.7 for n in n_rows))
    axes = fig.subplots(len(scenes), 1, squeeze=False)[:, 0]
    states = set()
    for ax, s in zip(axes, scenes):
        rs = [r for r in ok if r.get("scene") == s]
        y = np.arange(len(rs), dtype=float)
        left = np.zeros(len(rs))
        for i, c in enumerate(stages):  # stage times (CUDA events), stacked
            v = np.nan_to_num(np.array([_num(r.get(c)) for r in rs]))
            ax.barh(y - 0.2, v, left=left, height=0.38, color=f"C{i}")
            left += v
        tot = np.array([_num(r.get("total_ms")) for r in rs])
        lo = np.array([(_spread(r, "total_ms") or (t, t))[0] for r, t in zip(rs, tot)])
        hi = np.array([(_spread(r, "total_ms") or (t, t))[1] for r, t in zip(rs, tot)])
        err = np.array([np.nan_to_num(tot - lo), np.nan_to_num(hi - tot)])
        bars = ax.barh(y + 0.2, np.nan_to_num(tot), height=0.38, color="0.55",
                       xerr=err if err.any() else None, error_kw={"lw": 0.8, "capsize": 2})
        for b, r in zip(bars, rs):
            st = validation_state(r)
            states.add(st)
            if _HATCH[st]:
                b.set_hatch(_HATCH[st])
                b.set_edgecolor("0.15")
        ax.set_yticks(y, [_photon_label(r, label_cols) for r in rs], fontsize=7)
        ax.invert_yaxis()
        ax.set_title(str(s), fontsize=9)
        ax.set_xlabel("ms", fontsize=8)
        ax.grid(True, axis="x", alpha=0.3)
    handles = [Patch(color=f"C{i}", label=c.removesuffix("_ms")) for i, c in enumerate(stages)]
    handles.append(Patch(color="0.55", label="frame (measured total_ms)"))
    handles += _invalid_legend(states)
    if any(_spread(r, "total_ms") for r in ok):
        handles.append(Line2D([], [], color="k", lw=0.8, marker="|", label="min–max over trials"))
    fig.suptitle(f"{exp.name}: stage times (upper bar, CUDA events per stage) and the measured frame\n"
                 "(lower bar, wall clock until the image is in GPU memory); the stages need not add up to it",
                 fontsize=9)
    fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncols=min(8, len(handles)))
    return _savefig(fig, out_dir / f"{exp.name}.png")


def _estimator_of(r) -> str:
    """A photons row's estimator (rows from before estimators existed: the paper's direct-vis)."""
    v = r.get("estimator")
    return "direct-vis" if _missing(v) else str(v)


def _photon_value(r, c):
    return _estimator_of(r) if c == "estimator" else r.get(c)


def _photon_label(r, cols) -> str:
    parts = []
    for c in cols:
        v = r.get(c)
        if c == "photons":
            parts.append(f"{_count_text(v)} photons")
        elif c == "passes":
            parts.append(f"{_fmt(v)} pass{'es' if _num(v) != 1 else ''}")
        elif c == "estimator":
            parts.append(_estimator_of(r))
        elif c in ("photon_groups", "photon_index", "layout", "strategy"):
            parts.append(str(v))
        else:
            parts.append(f"{c.replace('_factor', '')} {_fmt(v)}")
    return ", ".join(parts) or config_label(r)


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
    cols = [c for c in KERNEL_VALUES if any(not _missing(r.get(c)) for r in ok)]
    inst = any(r.get("instances", 1) > 1 for r in ok)
    commits = _several_commits(ok)
    hdr = ["strategy", "layout", "kernel", "stage", *cols, *(["instances"] if inst else []), "paper registers",
           "ours/paper", "paper occupancy", *(["commit"] if commits else [])]
    body = []
    for r in ok:
        preg, prr = _paper_value(exp, r, "registers")
        _, pro = _paper_value(exp, r, "occupancy")
        body.append([r.get("strategy"), r.get("layout"), _kernel_name(r), r["stage"],
                     *[r.get(c) for c in cols], *([r.get("instances", 1)] if inst else []),
                     _paper_shown(prr, "registers"), ratio(q_of(r, "registers"), q_paper(preg)) if prr else "–",
                     _paper_shown(pro, "occupancy"), *([_commit_cell(r)] if commits else [])])
    lines = []
    if inst:
        lines += ["instances: identical rows (same kernel, registers, local and shared memory) of one "
                  "configuration, merged; variants of a kernel name that differ are listed apart.", ""]
    lines += _md(hdr, body)
    pngs = []
    names: dict[str, int] = {}
    regs = []
    for r in ok:
        base = f"{r.get('strategy')} / {r.get('layout')}: {_kernel_name(r)}"
        names[base] = names.get(base, 0) + 1
        regs.append((base + (f" (variant {names[base]})" if names[base] > 1 else ""), _num(r.get("registers")),
                     str(r.get("stage", ""))))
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


BUILD_PEERS = ("bvh-sah", "bvh-lbvh", "mitsuba")   # builders the kd-gpu build is compared with


def _build_label(r) -> str:
    kp = _params_of(r, "kd_params")
    return str(r.get("builder")) + (" kd[" + ", ".join(f"{k}={v}" for k, v in kp.items()) + "]" if kp else "")


def _build_pairs(series: dict, a: str, b: str) -> list[tuple[dict, dict]]:
    """(row of builder a, row of builder b) on each scene both built."""
    rb = {str(r.get("scene")): r for r in series.get(b, [])}
    return [(r, rb[str(r.get("scene"))]) for r in series.get(a, []) if str(r.get("scene")) in rb]


# Rows from before `timed_from` was recorded: what the builders did then.
OLD_TIMED_FROM = {"kd-gpu": "rows measured before the upload was moved out of the clock: the upload is inside "
                            "the timed build",
                  "kd-cpu": "host arrays (a CPU build)"}


def _timed_from(r) -> str:
    v = r.get("timed_from")
    if not _missing(v) and str(v).strip():
        return str(v)
    return OLD_TIMED_FROM.get(str(r.get("builder")), "device arrays")   # bvh-* and mitsuba: device arrays


def _timed_from_text(rows: list[dict]) -> str:
    by: dict[str, list[str]] = {}
    for r in rows:
        names = by.setdefault(_timed_from(r), [])
        if _build_label(r) not in names:
            names.append(_build_label(r))
    return "; ".join(f"{', '.join(names)}: {w}" for w, names in by.items())


def _style_build(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    metric = exp.report.get("metric", "build_ms")
    series = scaling_series(ok, metric)  # config_label names a build row by its builder
    scenes = sorted({(str(r.get("scene")), _num(r.get("triangles"))) for r in ok if not _missing(r.get("scene"))},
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
        line += [_shown(by[(c, scene)], metric) if (c, scene) in by else "–" for c in series]
        g = by.get(("kd-gpu", scene))
        if "kd-cpu" in series and "kd-gpu" in series:
            c = by.get(("kd-cpu", scene))
            line.append(ratio(q_of(c, metric, "kd-cpu"), q_of(g, metric, "kd-gpu")) if c and g else "–")
        for c in (peers if "kd-gpu" in series else []):
            b = by.get((c, scene))
            line.append(ratio(q_of(g, metric, "kd-gpu"), q_of(b, metric, c)) if g and b else "–")
        body.append(line)
    lines = [f"{metric} of each builder (median over the repeats; kd-trees end in host memory). Where the "
             f"triangles were when the clock started, as the rows record it: {_timed_from_text(ok)}.", ""]
    lines += _md(hdr, body)

    counts = ("nodes", "leaves", "empty_leaves", "depth", "depth_limit", "refs")   # integers here (not for rays rows)
    kd = [{**r, **{c: int(_num(r[c])) for c in counts if _num(r.get(c)).is_integer()}}
          for r in ok if str(r.get("builder", "")).startswith("kd-")]
    if kd:
        kd.sort(key=lambda r: (_num(r.get("triangles")), str(r.get("builder"))))
        cols = [("sah_cost", "SAH cost"), ("sah_vs_cpu", "SAH / cpu's"), ("nodes", "nodes"), ("leaves", "leaves"),
                ("empty_leaves", "empty leaves"), ("depth", "depth"), ("depth_limit", "depth limit"),
                ("refs_per_triangle", "references / triangle"), ("memory_mb", "memory MB"),
                ("same_tree_as_cpu", "the cpu builder's tree")]
        cols = [(c, h) for c, h in cols if any(not _missing(r.get(c)) for r in kd)]
        lines += ["### The kd-trees", "",
                  "SAH cost: (C_T Σ A(inner) + C_I Σ N A(leaf)) / A(root); memory: node, leaf and reference "
                  "arrays of the tree.", ""]
        lines += _md(["scene", "builder", *[h for _, h in cols]],
                     [[r.get("scene"), _build_label(r), *[_shown(r, c) for c, _ in cols]] for r in kd])

    pngs = []
    if series:
        pngs.append(_plot_build(exp, metric, series, out_dir))
        lines += ["![build](build.png)", ""]
    return lines, pngs


def _plot_build(exp, metric, series, out_dir: Path) -> Path:
    from matplotlib.lines import Line2D
    fig = _figure(8, 5)
    ax = fig.subplots()
    states = set()
    for i, (c, rs) in enumerate(series.items()):
        col = f"C{i}"
        n = np.array([_num(r["triangles"]) for r in rs])
        y = np.array([_num(r[metric]) for r in rs])
        good = np.array([_valid(r) for r in rs])
        states |= {validation_state(r) for r in rs if not _valid(r)}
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
    return _savefig(fig, out_dir / "build.png")


STYLES = {"table": _style_table, "stages": _style_stages, "scaling": _style_scaling,
          "photons": _style_photons, "kernels": _style_kernels, "build": _style_build}


# -- provenance -----------------------------------------------------------------------------
# The code that produced a row: the engine and the harness code that measures, checks and times
# it (a change to any of these can change a number); the report, the CLI and the docs cannot.
MEASURED_CODE = ("engine/", "harness/bench/measure.py", "harness/bench/__init__.py", "harness/bench/agreement.py",
                 "harness/studies/equal_time.py", "harness/studies/estimator_study.py", "harness/bench/cluster.py",
                 "harness/studies/cluster_overhead.py", "reference/mitsuba.py")
# What git says when it cannot check a commit (as opposed to the rows recording none).
GIT_UNKNOWN = ("git is not available here", "not a git checkout", "commit unknown to git", "git diff failed")
STALE_FILES_SHOWN = 6   # the README's stale clause names this many files, then "and N more"


def _git(args: list[str], root: Path) -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None


def measured_code_changes(commit: str, root: str | os.PathLike | None = None,
                          against: str | None = None) -> tuple[list[str] | None, str]:
    """(files of MEASURED_CODE that differ between ``commit`` and ``against`` in ``root``, ""),
    or (None, why it cannot be told: no commit recorded, git unavailable, commit unknown to git).
    ``against`` None: the working tree, untracked files there counting as changes (what a report
    made now stands beside); a revision such as "HEAD": that commit (what is committed)."""
    root = Path(root) if root is not None else ROOT
    if _missing(commit) or str(commit).strip().lower() in NO_COMMIT:
        return None, "no commit recorded"
    commit = str(commit).strip()
    r = _git(["rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}"], root)
    if r is None:
        return None, "git is not available here"
    if r.returncode != 0:
        top = _git(["rev-parse", "--show-toplevel"], root)
        if top is None or top.returncode != 0:
            return None, f"{root} is not a git checkout"
        return None, "commit unknown to git"
    d = _git(["diff", "--name-only", commit, *([against] if against else []), "--", *MEASURED_CODE], root)
    if d is None or d.returncode != 0:
        return None, "git diff failed"
    files = [f for f in d.stdout.splitlines() if f.strip()]
    if against is None:
        u = _git(["ls-files", "--others", "--exclude-standard", "--", *MEASURED_CODE], root)
        files += [f"{f} (untracked)" for f in (u.stdout.splitlines() if u and u.returncode == 0 else []) if f.strip()]
    return sorted(dict.fromkeys(files)), ""


def provenance(rows: list[dict], root: str | os.PathLike | None = None, against: str | None = None,
               cache: dict | None = None) -> list[dict]:
    """Per commit of the rows: {commit, rows, files (MEASURED_CODE changes) or None, problem,
    stale}; ``against`` as in :func:`measured_code_changes`; ``cache``: a dict to share git's
    answers between calls (one README asks about the same commit for every experiment)."""
    counts: dict[str, int] = {}
    for r in rows:
        counts[_commit(r)] = counts.get(_commit(r), 0) + 1
    cache = {} if cache is None else cache
    out = []
    for c, n in counts.items():
        if (c, against) not in cache:
            cache[(c, against)] = measured_code_changes(c, root, against)
        files, problem = cache[(c, against)]
        out.append({"commit": c, "rows": n, "files": files, "problem": problem,
                    "stale": bool(problem) or bool(files)})
    return out


def _measured_code_text() -> str:
    return "engine/ and the measuring code: " + ", ".join(p for p in MEASURED_CODE if p != "engine/")


def provenance_lines(prov: list[dict], what: str = "these results") -> list[str]:
    """The warning block for the top of a README (empty when nothing is stale)."""
    stale = [p for p in prov if p["stale"]]
    if not stale:
        return []
    out = [f"> **⚠ Stale: {what} may not match the code.** The code that produced the rows "
           f"({_measured_code_text()}) in the working tree differs from the commit the rows were measured at, "
           "or that commit cannot be checked; re-run the experiment to make them current.", ">"]
    for p in stale:
        if p["problem"]:
            out.append(f"> - commit {p['commit']} ({p['rows']} rows): {p['problem']}")
        else:
            out.append(f"> - commit {p['commit']} ({p['rows']} rows): {len(p['files'])} file(s) of the measured "
                       f"code changed since: {', '.join(p['files'])}")
    return out + [""]


def provenance_summary(prov: list[dict]) -> str:
    parts = []
    for p in prov:
        if p["stale"]:
            parts.append(f"{p['commit']}: {p['problem']}" if p["problem"]
                         else f"{p['commit']}: {len(p['files'])} file(s) of the measured code changed")
    return "; ".join(parts)


def git_cannot_tell(problem: str) -> bool:
    """True where a provenance problem is git's (no checkout, no git, a commit it lacks: a
    shallow clone), not the rows' (no commit recorded)."""
    return any(g in problem for g in GIT_UNKNOWN)


def stale_clause(prov: list[dict]) -> str:
    """One clause for a README line: "" when every commit of its rows matches, else e.g.
    ``⚠ stale (measured at cb6999e; since changed: engine/a.py, … and 33 more)`` or
    ``⚠ staleness unknown (measured at abc1234: commit unknown to git)``."""
    total = sum(p["rows"] for p in prov)
    several = len(prov) > 1
    stale, unknown = [], []
    for p in prov:
        at = "no commit recorded" if p["commit"] == "unknown" else f"measured at {p['commit']}"
        if several:
            at += f", {p['rows']} of {total} rows"
        if p["problem"]:
            why = "not a git checkout" if "not a git checkout" in p["problem"] else p["problem"]  # no local path
            unknown.append(at if p["commit"] == "unknown" else f"{at}: {why}")
        elif p["files"]:
            # the measuring code's few files first: engine/'s many would hide them
            shown = sorted(p["files"], key=lambda f: (f.startswith("engine/"), f))[:STALE_FILES_SHOWN]
            more = len(p["files"]) - len(shown)
            stale.append(f"{at}; since changed: {', '.join(shown)}" + (f" and {more} more" if more else ""))
    parts = ([f"stale ({'; '.join(stale)})"] if stale else []) + \
        ([f"staleness unknown ({'; '.join(unknown)})"] if unknown else [])
    return ("⚠ " + "; ".join(parts)) if parts else ""


# -- the report -----------------------------------------------------------------------------
def _images(rows: list[dict], out_dir: Path) -> list[str]:
    lines = []
    for r in rows:
        for k, v in r.items():
            if "image" not in k or not isinstance(v, str):
                continue
            p = Path(v)
            if not p.is_absolute():  # recorded relative to the project (harness/bench/__init__.py)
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


def _what(r) -> str:
    """What a row measured beyond its configuration: the ray type, or photons x passes with
    the photon groups and index settings."""
    if not _missing(r.get("ray_type")):
        return str(r["ray_type"])
    if _missing(r.get("photons")):
        return ""
    extra = [str(r.get(k)) if k in ("photon_groups", "photon_index", "estimator") else f"{k} {_fmt(r.get(k))}"
             for k in ("photon_groups", "photon_index", "cell_factor", "cut_factor", "estimator")
             if not _missing(r.get(k))]
    return f"{_fmt(r.get('photons'))} × {_fmt(r.get('passes'))}" + "".join(f", {e}" for e in extra)


def _validation_sections(ok: list[dict], columns) -> list[str]:
    failed = [r for r in ok if validation_state(r) == "failed"]
    unchecked = [r for r in ok if validation_state(r) == "unchecked"]
    L: list[str] = []
    vcols = validation_columns(columns)
    if failed:
        L += ["## Failed validation", "",
              "These rows disagree with their reference (the validation columns say what was compared and "
              "what differed); their numbers are shown in parentheses with ✗, and ratios with them only in "
              "the columns marked unvalidated.", ""]
        L += _md(["configuration", "scene", "ray type / photons", *vcols],
                 [[config_label(r), r.get("scene"), _what(r), *[r.get(c) for c in vcols]] for r in failed])
    if unchecked:
        L += ["## Not validated", "",
              "These rows say validated but carry no evidence of a check (no mismatch or validation column): "
              "their measure compared nothing. Their numbers are shown in parentheses with ?, and ratios with "
              "them only in the columns marked unvalidated.", ""]
        L += _md(["configuration", "scene", "ray type / photons", "validated"],
                 [[config_label(r), r.get("scene"), _what(r), r.get("validated")] for r in unchecked])
    return L


def _legend(ok: list[dict], style: str) -> list[str]:
    L = []
    n = max((r.get("_trials", 1) for r in ok), default=1)
    if style != "kernels":
        if n <= 1:
            L.append("*Trials: one per configuration, so the spread between runs is unknown and no ratio "
                     "between two configurations below is tested against noise (set `trials = N` in [fixed] "
                     "for N interleaved trials).*")
        else:
            lo = min(r.get("_trials", 1) for r in ok)
            L.append(f"*Trials: {_fmt_range(lo, n)} per configuration, interleaved. A value is the median over "
                     "trials with the min–max of the per-trial values in parentheses; a ratio between two "
                     "configurations whose ranges overlap is marked ≈ (within noise): it is not a difference.*")
    states = {validation_state(r) for r in ok}
    if states - {"ok"}:
        L.append("*(value) ✗: the row failed validation; (value) ?: the row was not validated. Neither gets a "
                 "plain ratio.*")
    return [*L, ""] if L else []


def _trials_text(rows: list[dict]) -> str:
    n = len({_trial(r) for r in rows})
    return f" over {n} trials" if n > 1 else ""


def counts_text(rows: list[dict], failed: list[dict], ok: list[dict], style: str = "table") -> str:
    """What a report measured, each count saying what it counts: configurations (trials merged,
    aggregate_trials; kernel style: distinct kernels) and the raw rows behind them, e.g.
    ``**configurations:** 2 (6 rows over 3 trials), 1 failed validation``."""
    unit = "distinct kernels" if style == "kernels" else "configurations"
    out = f"**{unit}:** {len(ok)} ({len(rows)} row{'s' if len(rows) != 1 else ''}{_trials_text(rows)})"
    n_f = sum(validation_state(r) == "failed" for r in ok)
    n_u = sum(validation_state(r) == "unchecked" for r in ok)
    out += f", {n_f} failed validation" + (f", {n_u} not validated" if n_u else "")
    if failed:
        cfgs = {str(r.get("point_key")) if not _missing(r.get("point_key")) else i for i, r in enumerate(failed)}
        out += (f"; {len(failed)} row{'s' if len(failed) != 1 else ''} ended in an error ({len(cfgs)} "
                f"configuration{'s' if len(cfgs) != 1 else ''})")
    return out


def coverage_gap(exp: Experiment, rows: list[dict], tiny: bool = False) -> str:
    """"" when the rows measure every (grid point, trial) of the experiment; else how many are
    missing (a run cut short, or a grid that grew since), so a partial table is never read as
    the whole experiment."""
    try:
        want = {(p.key, t) for p in exp.points(tiny=tiny) for t in range(exp.trials(tiny))}
    except Exception:
        return ""
    def trial(r):
        t = _num(r.get("trial"))
        return 0 if math.isnan(t) else int(t)  # a table from before trials: trial 0
    have = {(str(r.get("point_key")), trial(r)) for r in rows if not _missing(r.get("point_key"))}
    missing = want - have
    if not want or not missing:
        return ""
    points = len({k for k, _ in missing})
    return (f"{len(want) - len(missing)} of {len(want)} (grid point, trial) measurements are in the results; "
            f"{len(missing)} are missing ({points} grid points): re-run `bench {exp.name} --resume`.")


def make_report(exp: Experiment, results: str | os.PathLike | None = None,
                out_dir: str | os.PathLike | None = None, tiny: bool = False, strict: bool = False,
                root: str | os.PathLike | None = None) -> dict:
    """Write ``README.md`` and the plots; returns ``{"readme": Path, "plots": [Path, ...],
    "stale": str}`` (``stale``: "" or a one-line summary of the commits whose measured code
    differs from the working tree of ``root``, default the project). ``strict``: stale results are an
    error (nothing is written)."""
    results = Path(results) if results is not None else default_results_path(exp, tiny)
    out_dir = Path(out_dir) if out_dir is not None else default_report_dir(exp, tiny)
    df = read_results(results)
    if not df.empty and "experiment" in df.columns:
        others = set(df["experiment"].dropna().astype(str)) - {exp.name}
        if others:
            raise PhotonbenchError(f"{results} holds results of experiment(s) {', '.join(sorted(others))}, not {exp.name}")
    rows, failed, ok = _prepare(df)
    prov = provenance(rows, root)
    stale = provenance_summary(prov)
    if stale and strict:
        raise PhotonbenchError(f"{exp.name}: stale results ({stale}); re-run the experiment, or report without --strict")
    out_dir.mkdir(parents=True, exist_ok=True)

    try:
        res_rel = os.path.relpath(results.resolve(), out_dir.resolve())
    except ValueError:
        res_rel = str(results)
    L = [f"# {exp.name}{' (tiny run)' if tiny else ''}", ""]
    L += provenance_lines(prov, "these results")
    L += [exp.description, "",
          f"**Paper:** {exp.reference}.  ", f"**Kind:** {', '.join(exp.kinds)}; "
          + counts_text(rows, failed, ok, exp.report_style) + f"; **results:** [{res_rel}]({res_rel}).", ""]
    if (gap := coverage_gap(exp, rows, tiny)):
        L += [f"> **Incomplete:** {gap}", ""]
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
    if rows:
        env.append(["git commit", ", ".join(f"{p['commit']}" + (f" ({p['rows']} rows)" if len(prov) > 1 else "")
                                            for p in prov)])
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
        L += _legend(ok, exp.report_style)
        lines, pngs = STYLES[exp.report_style](exp, ok, out_dir)
        L += lines
    else:
        L += ["No successful rows yet.", ""]

    L += _validation_sections(ok, list(df.columns))

    if failed:
        L += ["## Errors", ""]
        L += _md(["configuration", "scene", "ray type / photons", *(["trial"] if "trial" in df.columns else []),
                  "error"],
                 [[config_label(r), r.get("scene"), _what(r), *([_trial(r)] if "trial" in df.columns else []),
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
    return {"readme": readme, "plots": pngs, "stale": stale}


# -- the top-level README's results section -------------------------------------------------
RESULTS_BEGIN = "<!-- results:begin -->"
RESULTS_END = "<!-- results:end -->"
README = ROOT / "README.md"
# Targets set by the project's issues (the CSVs cannot hold them).
KD_VS_BVH_TARGET = 1.5          # issue 12: best kd-tree strategy >= 1.5x warp-bvh (SAH), same run
KD_VS_MITSUBA_TARGET = 1.2      # issue 12: and >= 1.2x Mitsuba's OptiX on the same rays
PHOTON_TARGETS = (              # issue 4: whole-frame times on an H100, coherent groups, one pass
    ({"scene": "cornell-box", "photons": 1 << 20, "passes": 1}, 3.3),
    ({"scene": "conference", "photons": 1 << 21, "passes": 1}, 100.0),
)
HEADLINE_ORDER = ("table1", "traversal", "traversal-goal", "traversal-scenes", "stages", "split-vs-multipass", "stack-depth", "registers", "scaling",
                  "build", "photons",
                  "photon-cells")


def _wrap(text: str, first: str = "- ", rest: str = "  ") -> list[str]:
    import textwrap
    return textwrap.wrap(text, width=100, initial_indent=first, subsequent_indent=rest,
                         break_long_words=False, break_on_hyphens=False)


def _commits_text(raw: list[dict]) -> str:
    cs = list(dict.fromkeys(_commit(r) for r in raw))
    known = [c for c in cs if c != "unknown"]
    out = ("commit " if len(known) == 1 else "commits ") + ", ".join(known) if known else ""
    if "unknown" in cs:
        out = (out + "; " if out else "") + "commit not recorded"
    return out


def _devices_text(raw: list[dict]) -> str:
    return ", ".join(str(d) for d in dict.fromkeys(r.get("device_name") for r in raw if not _missing(r.get("device_name"))))


def _head(name: str, raw: list[dict], ok: list[dict], noise: bool = True) -> str:
    n = max((r.get("_trials", 1) for r in ok), default=1)
    bits = [b for b in (_devices_text(raw), _commits_text(raw)) if b]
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
                str(r.get(pivot)) if pivot and not _missing(r.get(pivot)) else "")
    return "; ".join(f"{lab} ({', '.join(p for p in pvs if p)}{': ' if any(pvs) else ''}{_STATE_WORDS[st]})"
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
    groups = (("ours", lambda r: r.get("kind") == "rays" and _is_ours(r)),
              ("Warp's BVH", lambda r: r.get("kind") == "rays" and not _is_ours(r)),
              ("Mitsuba", lambda r: r.get("kind") == "mitsuba-rays"))
    how: dict[str, list[str]] = {}
    recorded = False
    for name, pred in groups:
        vals = list(dict.fromkeys(None if _missing(r.get("timing")) or str(r.get("timing")) == "" else str(r["timing"])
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
    wall = any(r.get("kind") == "mitsuba-rays" and not _missing(r.get("wall_median_ms")) for r in rows)
    return f"Times: {text}" + ("; Mitsuba's host-clock figure (launch to synchronisation) in brackets" if wall else "") + "."


def _wall_metric(metric: str) -> str | None:
    return {"fps": "wall_fps", "mrays_per_s": "wall_mrays_per_s", "median_ms": "wall_median_ms"}.get(metric)


def _peer_figure(r, metric: str, unit: str = "") -> str:
    """A peer's figure by its kernels' time, with its host-clock figure in brackets where the row has one."""
    w = _wall_metric(metric)
    s = _fmt_spread(r, metric) + unit
    return s + (f" [wall clock {_fmt_spread(r, w)}{unit}]" if w and not _missing(r.get(w)) else "")


def _h_traversal(exp: Experiment, raw, ok, other_peers=None) -> list[str]:
    metric = exp.report.get("metric", "mrays_per_s")
    pivot = exp.report.get("columns", "ray_type")
    pvals = list(dict.fromkeys(r.get(pivot) for r in ok))
    good = sum(_valid(r) for r in ok)
    parts = [f"{len(ok)} configurations ({good} validated), Mrays/s of traversal only."]
    for pv, k, b, m, rb, rm in kd_vs_peers(ok, metric, pivot, pvals, other_peers):
        bits = [f"best kd-tree {config_label(k)} {_fmt_spread(k, metric)}"]
        if b is not None:
            bits.append(f"Warp's BVH (SAH) {_fmt_spread(b, metric)}" + ("" if _valid(b) else " (failed validation)"))
        if m is not None:
            bits.append(f"{config_label(m)} {_peer_figure(m, metric)}" + ("" if _valid(m) else " (failed validation)")
                        + (f" (in {m['_experiment']}, faster than this experiment's own Mitsuba rows)"
                           if m.get("_experiment") else ""))
        parts.append(f"{pv}: " + ", ".join(bits) + ".")
    if (tt := _timing_text(ok)):
        parts.append(tt)
    parts += _peers_text(ok, metric, pivot, pvals, other_peers)
    return _wrap(_head(exp.name, raw, ok) + " " + " ".join(parts))


def _h_table1(exp: Experiment, raw, ok, other_peers=None) -> list[str]:
    metric = "fps"
    pivot = exp.report.get("columns", "ray_type")
    pvals = list(dict.fromkeys(r.get(pivot) for r in ok))
    scene = ", ".join(dict.fromkeys(str(r.get("scene")) for r in ok))
    res = ", ".join(dict.fromkeys(str(r.get("resolution")) for r in ok if not _missing(r.get("resolution"))))
    parts = [f"`{scene}` at {res}."]
    per = []
    for pv in pvals:
        uber = sorted([r for r in ok if r.get("kind") == "rays" and _is_ours(r) and _valid(r)
                       and r.get("layout") == "uber" and _same(r.get(pivot), pv)], key=lambda r: -_num(r.get(metric)))
        if uber:
            per.append(f"{pv}: " + ", ".join(
                f"{config_label(r)} {_fmt_spread(r, metric)} FPS ({_fmt_spread(r, 'mrays_per_s')} Mrays/s)"
                for r in uber))
    if per:
        parts.append("Validated uber kernels, fastest first, " + "; ".join(per) + ".")
    # Mitsuba on the traversal-only rays alone: its primary(+shadow) rows do no shading, our frames do
    mit = [r for r in ok if r.get("kind") == "mitsuba-rays" and _valid(r) and str(r.get("ray_type")) in TRAVERSAL_RAY_TYPES]
    if mit:
        parts.append(f"{config_label(mit[0])}, traversal only: " + ", ".join(
            f"{r.get('ray_type')} {_peer_figure(r, metric, ' FPS')}" for r in mit) + ".")
    paper = [(p.get(pivot), p[metric]) for p in exp.paper_results if p.get("work") == THIS_PAPER and metric in p]
    if paper:
        parts.append(f"The paper ({exp.paper.get('device', 'its GPU').split(',')[0].split(' (')[0]}): "
                     + ", ".join(f"{_fmt(v)} FPS ({pv})" for pv, v in paper) + ".")
    bad = _unvalidated_text([r for r in ok if r.get("kind") in ("rays", "mitsuba-rays")], pivot)
    if bad:
        parts.append(f"Left out of these numbers: {bad}.")
    if (tt := _timing_text(ok)):
        parts.append(tt)
    parts += _peers_text(ok, metric, pivot, pvals, other_peers)
    # layouts against the uber kernel, same strategy and ray type, both validated
    by: dict = {}
    for r in ok:
        if r.get("kind") == "rays" and _is_ours(r):
            by[(config_label(r, omit="layout"), str(r.get(pivot)), r.get("layout"))] = r
    lay = []
    for layout in ("split", "multipass"):
        rs = [ratio(q_of(u, metric, "uber"), q_of(by[(c, pv, layout)], metric, layout))
              for (c, pv, lo), u in by.items() if lo == "uber" and (c, pv, layout) in by]
        good = [x for x in rs if x.ok]
        if good:
            lay.append(f"{layout} {_range_x(good)} ({len(good)} validated pairs"
                       + (f"; {len(rs) - len(good)} left out, unvalidated" if len(rs) > len(good) else "") + ")")
    if lay:
        parts.append("Time of the paper's kernel layouts over the uber kernel's (same strategy and ray type): "
                     + ", ".join(lay) + ".")
    return _wrap(_head("table1", raw, ok) + " " + " ".join(parts))


def _h_stages(exp: Experiment, raw, ok) -> list[str]:
    good = [r for r in ok if _valid(r) and all(not math.isnan(_num(r.get(c))) for _, c in STAGES)]
    if not good:
        return _wrap(_head(exp.name, raw, ok, noise=False) + " no validated row with stage times.")
    shares = []
    for r in good:
        ms = [_num(r.get(c)) for _, c in STAGES]
        shares.append([100 * m / sum(ms) for m in ms])
    cfg = ", ".join(dict.fromkeys(config_label(r) for r in good))
    scenes = ", ".join(dict.fromkeys(str(r.get("scene")) for r in good))
    rts = ", ".join(dict.fromkeys(str(r.get("ray_type")) for r in good))
    split = ", ".join(f"{name} {min(s[i] for s in shares):.0f}–{max(s[i] for s in shares):.0f}%"
                      for i, (name, _) in enumerate(STAGES))
    paper = [p for p in exp.paper_results if p.get("work") == THIS_PAPER]
    ptxt = "; ".join(f"{p.get('scene')} " + "/".join(_fmt(p[f'{n}_pct']) if f"{n}_pct" in p else "–" for n, _ in STAGES)
                     + "%" for p in paper)
    return _wrap(_head(exp.name, raw, ok, noise=False) + f" {cfg} on {scenes} ({rts}): {split} of "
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
        n_params = len(_params_of(r))
        groups.setdefault(g, {"rows": [], "params": n_params > 0})["rows"].append(r)
    parts = []
    for g, d in groups.items():
        per = []
        for pv in pvals:
            b = _base_row(ok, baseline, pivot, pv)
            rs = [r for r in d["rows"] if (pivot is None or _same(r.get(pivot), pv))]
            if b is None or not rs or any(r is b for r in rs):
                continue
            per.append(f"{_range_x([_slowdown(r, b, metric, higher) for r in rs])} ({pv})" if pivot else
                       _range_x([_slowdown(r, b, metric, higher) for r in rs]))
        if per:
            n = len({json.dumps(_params_of(r), sort_keys=True) for r in d["rows"]})
            parts.append(f"{g}{f' ({n} settings)' if n > 1 else ''} " + ", ".join(per))
    paper = [p for p in exp.paper_results if p.get("work") == THIS_PAPER and "slowdown" in p and _num(p["slowdown"]) != 1]
    ptxt = "; ".join(f"{_fmt(p['slowdown'])}x at " + ", ".join(f"{k} {v}" for k, v in p.items() if k in MATCH_KEYS)
                     for p in paper)
    bad = _unvalidated_text(ok, pivot)
    base = ", ".join(f"{k} = {v}" for k, v in baseline.items())
    return _wrap(_head(exp.name, raw, ok) + f" time against the baseline ({base}; below 1: faster), validated "
                 "rows: " + "; ".join(parts) + "." + (f" The paper: {ptxt}." if ptxt else "")
                 + (f" Left out: {bad}." if bad else ""))


def _h_registers(exp: Experiment, raw, ok) -> list[str]:
    ks = [{**r, "stage": kernel_stage(r)} for r in ok]
    parts = []
    for layout in dict.fromkeys(r.get("layout") for r in ks):
        bits = []
        for st in dict.fromkeys(r["stage"] for r in ks if r.get("layout") == layout):
            rs = [r for r in ks if r.get("layout") == layout and r["stage"] == st and not math.isnan(_num(r.get("registers")))]
            if not rs:
                continue
            regs = [_num(r["registers"]) for r in rs]
            occ = [_num(r.get("occupancy")) for r in rs if not math.isnan(_num(r.get("occupancy")))]
            bits.append(f"{st} {_fmt_range(min(regs), max(regs))}" + (f" (occupancy {_fmt_range(min(occ), max(occ))})"
                                                                       if occ and st in ("uber", "traversal") else ""))
        parts.append(f"{layout}: " + ", ".join(bits))
    paper = [p for p in exp.paper_results if p.get("work") == THIS_PAPER and "registers" in p]
    ptxt = ", ".join(f"{p.get('stage')} {_fmt(p['registers'])}" + (f" (occupancy {_fmt(p['occupancy'])})"
                                                                  if "occupancy" in p else "") for p in paper)
    return _wrap(_head(exp.name, raw, ok, noise=False) + " registers per thread of every kernel, over the strategies: "
                 + "; ".join(parts) + "." + (f" The paper's: {ptxt}." if ptxt else ""))


def _h_scaling(exp: Experiment, raw, ok) -> list[str]:
    metric = exp.report.get("metric", "fps")
    series = scaling_series(ok, metric)
    parts, partial = [], []
    for c, rs in series.items():
        good = [r for r in rs if _valid(r)]
        if len(good) < len(rs):
            partial.append(f"{c} ({len(rs) - len(good)} of {len(rs)} points failed or lack validation)")
        if len(good) < 2:
            continue
        fs = {(f.power, f.method): f for f in _fits.fit_all([_num(r["triangles"]) for r in good],
                                                           [_num(r[metric]) for r in good])}
        a, b = good[0], good[-1]
        parts.append(f"{c} {_fmt_spread(a, metric)} → {_fmt_spread(b, metric)} {metric.upper() if metric == 'fps' else metric} "
                     f"({a.get('scene')} → {b.get('scene')}{', validated points only' if len(good) < len(rs) else ''}; "
                     f"R² of a/log N {_fmt(fs[(1, 'anchored')].r2)} anchored, {_fmt(fs[(1, 'lsq')].r2)} least squares)")
    tri = sorted(_num(r.get("triangles")) for r in ok if not math.isnan(_num(r.get("triangles"))))
    span = f" {_fmt(int(tri[0]))} to {_fmt(int(tri[-1]))} triangles:" if tri else ""
    return _wrap(_head(exp.name, raw, ok, noise=False) + span + " " + "; ".join(parts) + "."
                 + (f" Partly unvalidated: {'; '.join(partial)}." if partial else ""))


BUILD_TARGETS = (("conference", 500.0), ("chairs-1024", 2000.0), ("chairs-4096", 8000.0))  # issue 13: kd-gpu, H100, ms


def _h_build(exp: Experiment, raw, ok) -> list[str]:
    metric = exp.report.get("metric", "build_ms")
    series = scaling_series(ok, metric)  # config_label names a build row by its builder
    parts = []
    gpu = [r for r in series.get("kd-gpu", []) if _valid(r)]
    if gpu:
        shown = [r for r in gpu if str(r.get("scene")) in dict(BUILD_TARGETS)] or gpu[-1:]
        parts.append("kd-gpu " + ", ".join(f"{r.get('scene')} {_fmt_spread(r, metric)} ms" for r in shown))
    pairs = _build_pairs(series, "kd-cpu", "kd-gpu")
    sp = [ratio(q_of(c, metric, "kd-cpu"), q_of(g, metric, "kd-gpu")) for c, g in pairs]
    if sp:
        parts.append(f"speed-up over kd-cpu {_range_x(sp)}")
    sah = [_num(r.get("sah_vs_cpu")) for r in gpu if not math.isnan(_num(r.get("sah_vs_cpu")))]
    if sah:
        parts.append(f"SAH cost over kd-cpu's {_fmt_range(min(sah), max(sah))}")
    for c in BUILD_PEERS:
        every = series.get(c, [])
        states = [validation_state(r) for r in every]
        rs = [r for r, st in zip(every, states) if st == "ok"]
        note = ""
        if not rs and every and all(st == "unchecked" for st in states):
            rs, note = every, " (time only, not validated)"  # older rows: the build checked nothing
        elif len(rs) < len(every):
            bad = [f"{r.get('scene')} {_STATE_WORDS[st]}" for r, st in zip(every, states) if st != "ok"]
            note = f" (validated scenes only; left out: {', '.join(bad)})"
        if rs:
            who = (f"Mitsuba's scene build ({rs[0].get('structure')}, {rs[0].get('variant')})" if c == "mitsuba" else
                   f"Warp's {c}")
            parts.append(f"{who}{note} {_fmt(rs[0].get(metric))} → "
                         f"{_fmt(rs[-1].get(metric))} ms ({rs[0].get('scene')} → {rs[-1].get('scene')})")
        elif every:
            parts.append(f"Warp's {c}: no time given, no row passed its validation" if c != "mitsuba" else
                         "Mitsuba's scene build: no time given, no row passed its validation")
    text = _head(exp.name, raw, ok, noise=False) + " " + "; ".join(parts) + "."
    if gpu and any("h100" in str(r.get("device_name", "")).lower() for r in gpu):
        verdict = []
        for scene, limit in BUILD_TARGETS:
            r = next((x for x in gpu if str(x.get("scene")) == scene), None)
            if r is not None:
                verdict.append(f"{scene} <= {limit / 1e3:g} s {'met' if _num(r.get(metric)) <= limit else 'not met'}")
        if verdict:
            text += " Issue-13 targets (kd-gpu, H100): " + ", ".join(verdict) + "."
    return _wrap(text + f" Timed from: {_timed_from_text(ok)}.")


def _no_validated(exp, raw, ok) -> list[str]:
    n_f = sum(validation_state(r) == "failed" for r in ok)
    n_u = sum(validation_state(r) == "unchecked" for r in ok)
    return _wrap(_head(exp.name, raw, ok, noise=False) + f" no configuration of this run passed a validation that could fail "
                 f"({n_u} not validated, {n_f} failed), so no number of it is given here; the report shows them "
                 "marked.")


def _pm_label(r) -> str:
    return f"{r.get('scene')} {_count_text(r.get('photons'))} × {_fmt(r.get('passes'))}"


def _count_text(n) -> str:
    n = int(_num(n)) if not math.isnan(_num(n)) else 0
    return f"{n >> 20}M" if n and n % (1 << 20) == 0 else f"{n >> 10}K" if n and n % 1024 == 0 else _fmt(n)


def _h_photons(exp: Experiment, raw, ok) -> list[str]:
    good = [r for r in ok if _valid(r) and not math.isnan(_num(r.get("total_ms")))]
    if not good:
        return _no_validated(exp, raw, ok)
    parts = []
    default = [r for r in good if (r.get("layout") in (None, "uber") or _missing(r.get("layout")))
               and _estimator_of(r) == "direct-vis"]  # the paper's method, against the paper
    for match, target in PHOTON_TARGETS:
        rs = [r for r in default if all(_same(r.get(k), v) for k, v in match.items())
              and str(r.get("photon_groups", "coherent")) == "coherent"]
        if rs:
            r = rs[0]
            t = q_of(r, "total_ms")
            hi = t.hi if t.has_spread else t.value
            lo = t.lo if t.has_spread else t.value
            verdict = "met" if hi <= target else "not met" if lo > target else "within noise of it"
            parts.append(f"{_pm_label(r)} pass: {_fmt_spread(r, 'total_ms')} ms (target at most {target:g} ms, "
                         f"issue 4: {verdict})")
    vs = []
    for r in default:
        pf, prf = _paper_value(exp, r, "fps")
        ps, prs = _paper_value(exp, r, "seconds")
        t, fps = _photon_frame(r)
        if prf is not None:
            vs.append(f"{_pm_label(r)} {_fmt_spread(r, 'total_ms')} ms against {_fmt(pf)} FPS "
                      f"({ratio(fps, q_paper(pf)).text()}x)")
        elif prs is not None:
            secs = Q(t.value / 1000, t.lo / 1000, t.hi / 1000, t.state)
            vs.append(f"{_pm_label(r)} {_fmt_spread(r, 'total_ms')} ms against {_fmt(ps)} s "
                      f"({ratio(q_paper(ps), secs).text()}x)")
    if vs:
        parts.append("uber layout against the paper: " + ", ".join(vs))
    # coherent against independent photon groups, the photon trace time
    by: dict = {}
    for r in good:
        key = tuple(str(r.get(k)) for k in ("scene", "photons", "passes", "layout", "photon_index", "cell_factor",
                                            "cut_factor")) + (_estimator_of(r),)
        by.setdefault(key, {})[str(r.get("photon_groups"))] = r
    per_scene: dict = {}
    for key, d in by.items():
        if "coherent" in d and "independent" in d:
            per_scene.setdefault(key[0], []).append(
                ratio(q_of(d["independent"], "trace_ms", "independent"), q_of(d["coherent"], "trace_ms", "coherent")))
    if per_scene:
        parts.append("photon trace time of independent photons over coherent groups: "
                     + ", ".join(f"{s} {_range_x(rs)}" for s, rs in per_scene.items()))
    return _wrap(_head(exp.name, raw, ok) + " validated rows: " + "; ".join(parts) + ".")


def _h_photon_cells(exp: Experiment, raw, ok) -> list[str]:
    good = [r for r in ok if _valid(r) and not math.isnan(_num(r.get("total_ms")))]
    if not good:
        return _no_validated(exp, raw, ok)
    parts = []
    for s in dict.fromkeys(r.get("scene") for r in good):
        kd = [r for r in good if r.get("scene") == s and r.get("photon_index") == "kd-cells"]
        hg = [r for r in good if r.get("scene") == s and r.get("photon_index") == "hashgrid"]
        if kd and hg:
            bk = min(kd, key=lambda r: _num(r["total_ms"]))
            bh = min(hg, key=lambda r: _num(r["total_ms"]))
            rt = ratio(q_of(bh, "total_ms", "hashgrid"), q_of(bk, "total_ms", "kd-cells"))
            parts.append(f"{s} {_fmt_spread(bk, 'total_ms')} ms (kd-cells, cell {_fmt(bk.get('cell_factor'))}, cut "
                         f"{_fmt(bk.get('cut_factor'))}) against {_fmt_spread(bh, 'total_ms')} ms (hashgrid, cell "
                         f"{_fmt(bh.get('cell_factor'))}): {rt.text()}x")
    return _wrap(_head(exp.name, raw, ok) + " fastest frame of each index, validated rows: " + "; ".join(parts) + ".")


PEER_HEADLINES = ("table1", "traversal", "traversal-goal", "traversal-scenes")  # headlines that compare with Mitsuba (other experiments' runs too)
_HEADLINES = {"table1": _h_table1, "traversal": _h_traversal, "traversal-goal": _h_traversal, "traversal-scenes": _h_traversal, "stages": _h_stages, "split-vs-multipass": _h_baseline,
              "stack-depth": _h_baseline, "registers": _h_registers, "scaling": _h_scaling,
              "photons": _h_photons, "photon-cells": _h_photon_cells, "build": _h_build}


def _h_generic(exp: Experiment, raw, ok) -> list[str]:
    good = sum(_valid(r) for r in ok)
    return _wrap(_head(exp.name, raw, ok, noise=False) + f" {len(ok)} configurations ({good} validated); see the report.")


def truthy(v) -> bool:
    """A CSV cell read as a boolean (True, "true", 1, "yes"); missing is False."""
    return not _missing(v) and str(v).strip().lower() in ("true", "1", "1.0", "yes")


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
               f"mean ratio {_fmt(mr)}" if not check_point(rel, mr)[0] else "validated false")
        left.append(f"{r.method} x {r.setting} ({why})")
    return good, left, check_point(0.0, 1.0)[1]


def _h_equal_time(reports_dir: Path, root: str | os.PathLike | None = None, cache: dict | None = None) -> list[str]:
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
        bits = [b for b in (_devices_text(raw), _commits_text(raw) if "git_commit" in df else "commit not recorded") if b]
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
            for est in equal_time._other_estimators(good):
                er = equal_time.ratios(good, f"{est} ")
                if er:
                    best = min(er, key=lambda x: x[2])
                    text += (f" {est}: best {best[2]:.2f} at {best[1] * 1e3:.0f} ms; "
                             + equal_time.goal_verdict(good, est, f"{est} ").replace("**", ""))
        out += _warned(_wrap(text), _readme_stale(raw, root, cache))
    return out


def _h_estimator_study(reports_dir: Path, root: str | os.PathLike | None = None, cache: dict | None = None) -> list[str]:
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
    bits = [b for b in (_devices_text(raw), _commits_text(raw)) if b]
    return _warned(_wrap(f"**estimators** (`reports/estimators`; {'; '.join(bits)}): " + estimator_study.headline(df)),
                   _readme_stale(raw, root, cache))


def _h_cluster(reports_dir: Path, root: str | os.PathLike | None = None, cache: dict | None = None) -> list[str]:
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
    bits = [b for b in (_devices_text(raw), _commits_text(raw)) if b]
    e = df.iloc[0]
    return _warned(_wrap(f"**cluster** (`reports/cluster`; {'; '.join(bits)}): {e['scene']} {e['width']}x{e['height']}, "
                         f"{int(e['photons']):,} photons in {e['passes']} passes, `--cluster local` (one pass actor per "
                         f"GPU) against `--device {e['device']}`: " + head.replace("**", "")), _readme_stale(raw, root, cache))


def _h_reference(reports_dir: Path) -> list[str]:
    """Image comparisons against committed Mitsuba references (``*_vs_reference.json`` of a
    report's images and the reference's JSON sidecar)."""
    out = []
    for js in sorted(reports_dir.glob("*/images/*_vs_reference.json")):
        try:
            m = json.loads(js.read_text())
        except (OSError, ValueError):
            continue
        name = js.parent.parent.name
        stem = js.name.removesuffix("_vs_reference.json")
        caption, ref = "", None
        try:  # the comparison image <stem>_vs_<reference settings>.png names the reference
            exp = load_experiment(name)
            for im in exp.report.get("images", []):
                f = Path(im["file"]).name
                if f.startswith(stem + "_vs_"):
                    caption = im.get("caption", "")
                    settings = f.removeprefix(stem + "_vs_").rsplit(".", 1)[0]
                    sidecar = ROOT / "reference" / stem.split("-")[0] / f"{settings}.json"
                    ref = json.loads(sidecar.read_text()) if sidecar.is_file() else None
        except (PhotonbenchError, OSError, ValueError):
            pass
        rtxt = ""
        if ref:
            host = ref.get("host", {}).get("gpu") or ref.get("host", {}).get("cpu", "")
            rtxt = (f"The {ref.get('scene')} {ref.get('width')}x{ref.get('height')} Mitsuba reference "
                    f"({ref.get('integrator')}, max_depth {ref.get('max_depth')}, {_fmt(ref.get('spp'))} spp, "
                    f"{ref.get('variant')}, {ref.get('render_seconds', 0):.0f} s on {host}, commit "
                    f"{ref.get('git_commit', 'not recorded')}) is committed in `reference/{ref.get('scene')}/`. ")
        what = caption.split(":")[0] if caption else stem
        out += _wrap(f"**reference** (`reports/{name}/images`): {rtxt}{what}: mean-radiance ratio "
                     f"{_fmt(m.get('mean_ratio'))}, relMSE {_fmt(m.get('relMSE'))}, HDR-FLIP {_fmt(m.get('FLIP'))}, "
                     f"SSIM {_fmt(m.get('SSIM'))}.")
    return out


def _readme_stale(raw: list[dict], root, cache: dict | None) -> str:
    """The stale clause of one README line: its rows' commits against HEAD (what is committed,
    so the section does not follow uncommitted edits)."""
    return stale_clause(provenance(raw, root, "HEAD", cache))


def _warned(lines: list[str], clause: str) -> list[str]:
    """A README bullet with the stale clause before it (the same paragraph in Markdown)."""
    if not clause or not lines:
        return lines
    return _wrap(clause) + ["  " + lines[0].removeprefix("- "), *lines[1:]]


def _readme_csvs(reports_dir: Path) -> list[Path]:
    """Every CSV the results section reads."""
    out = [reports_dir / n / "results.csv" for n in list_experiments()]
    out += sorted((reports_dir / "equal-time").glob("*.csv"))
    out += [reports_dir / "estimators" / "results.csv", reports_dir / "cluster" / "results.csv"]
    return [p for p in out if p.is_file()]


def results_commits(reports_dir: str | os.PathLike | None = None) -> list[str]:
    """The commits recorded by the rows behind the results section ("unknown": none recorded)."""
    import pandas as pd
    reports_dir = Path(reports_dir) if reports_dir is not None else REPORTS_DIR
    commits: dict[str, None] = {}
    for csv in _readme_csvs(reports_dir):
        df = pd.read_csv(csv, dtype={"git_commit": str}, usecols=lambda c: c == "git_commit")
        for c in (df["git_commit"] if "git_commit" in df else ["unknown"]):
            commits[_commit({"git_commit": c})] = None
    return list(commits)


def readme_results(reports_dir: str | os.PathLike | None = None, root: str | os.PathLike | None = None) -> str:
    """The results section of the top-level README, from the committed results: headline
    numbers only from validated rows, ratios and noise under the report's rules, the device and
    commit of every experiment, and a stale warning on every line whose rows' commit differs
    from HEAD of ``root`` (default the project) in MEASURED_CODE. The files and git's HEAD decide
    it (not the working tree)."""
    reports_dir = Path(reports_dir) if reports_dir is not None else REPORTS_DIR
    L = [*_wrap("Generated by `python -m harness report --readme` from `reports/*/results.csv`, "
         "`reports/equal-time/*.csv`, `reports/cluster/results.csv` and the image metrics in `reports/*/images/`, "
         "and git (a test checks that it matches them at HEAD). Numbers come only from rows that passed a "
         "validation that can fail; a ratio is a plain number only between validated rows; with several trials "
         "a ratio whose ranges overlap is marked ≈ (within noise). A line starts with ⚠ stale where the code "
         f"that produced its rows ({_measured_code_text()}) changed between the rows' commit and HEAD, naming "
         "the files, and with ⚠ staleness unknown where git cannot tell (e.g. a shallow clone that lacks the "
         "commit): re-run that experiment before trusting its numbers. Each `reports/<experiment>/README.md` has "
         "the full tables beside the paper's numbers, the rows that failed or lack validation, the plots, the "
         "raw `results.csv` (device, versions, commit and date in every row) and the same warning at the top "
         "against the working tree.", first="", rest=""), ""]
    cache: dict = {}
    names = [n for n in HEADLINE_ORDER if n in list_experiments()] + \
        [n for n in list_experiments() if n not in HEADLINE_ORDER]
    loaded = {}
    for name in names:
        csv = reports_dir / name / "results.csv"
        if csv.is_file():
            loaded[name] = _prepare(read_results(csv))
    # The Mitsuba peer measured on the same rays in several experiments: each headline judges the
    # targets against its fastest validated run of the same commit (the conservative choice).
    mitsuba = {n: [{**r, "_experiment": n} for r in v[2] if r.get("kind") == "mitsuba-rays"] for n, v in loaded.items()}
    for name, (raw, _, ok) in loaded.items():
        if not ok:
            continue
        exp = load_experiment(name)
        fn = _HEADLINES.get(name, _h_generic)
        if name in PEER_HEADLINES:
            others = [r for n, rows in mitsuba.items() if n != name for r in rows]
            lines = fn(exp, raw, ok, others)
        else:
            lines = fn(exp, raw, ok)
        L += _warned(lines, _readme_stale(raw, root, cache))
    L += _h_equal_time(reports_dir, root, cache)
    L += _h_estimator_study(reports_dir, root, cache)
    L += _h_cluster(reports_dir, root, cache)
    L += _h_reference(reports_dir)
    return "\n".join(L).rstrip() + "\n"


def update_readme(readme: str | os.PathLike | None = None, reports_dir: str | os.PathLike | None = None,
                  root: str | os.PathLike | None = None) -> bool:
    """Rewrite the text between the results markers of the README; True if it changed."""
    readme = Path(readme) if readme is not None else README
    text = readme.read_text(encoding="utf-8")
    if text.count(RESULTS_BEGIN) != 1 or text.count(RESULTS_END) != 1 or text.index(RESULTS_BEGIN) > text.index(RESULTS_END):
        raise PhotonbenchError(f"{readme}: needs one {RESULTS_BEGIN} line before one {RESULTS_END} line")
    head, rest = text.split(RESULTS_BEGIN, 1)
    _, tail = rest.split(RESULTS_END, 1)
    new = f"{head}{RESULTS_BEGIN}\n{readme_results(reports_dir, root)}{RESULTS_END}{tail}"
    if new == text:
        return False
    write_atomic_text(readme, new)
    return True


def readme_section(readme: str | os.PathLike | None = None) -> str:
    """The text between the markers (for the test that it matches :func:`readme_results`)."""
    text = Path(readme or README).read_text(encoding="utf-8")
    return text.split(RESULTS_BEGIN, 1)[1].split(RESULTS_END, 1)[0].lstrip("\n")


# -- CLI --------------------------------------------------------------------------------------
def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``report [EXPERIMENT] [--results CSV] [--tiny] [--out-dir DIR] [--strict] [--readme]``."""
    p = subparsers.add_parser(
        "report", help="tables (README.md) and plots of an experiment's results beside the paper's",
        description="Write reports/<name>/README.md and PNG plots from the experiment's results.csv; "
                    "--readme rewrites the results section of the top-level README.md from reports/.")
    p.add_argument("experiment", metavar="EXPERIMENT", nargs="?", help="a name in experiments/ or a .toml path")
    p.add_argument("--results", metavar="CSV", default=None, help="results file (default reports/<name>/results.csv)")
    p.add_argument("--tiny", action="store_true", help="the --tiny run: reports/<name>/tiny/")
    p.add_argument("--out-dir", metavar="DIR", default=None, help="where README.md and plots go (default reports/<name>/)")
    p.add_argument("--strict", action="store_true",
                   help="refuse results whose commit's measured code (engine/, harness/bench/measure.py, ...) differs "
                        "from the working tree (default: mark them stale)")
    p.add_argument("--readme", action="store_true",
                   help="rewrite README.md between <!-- results:begin --> and <!-- results:end --> from reports/")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    if not args.experiment and not args.readme:
        raise PhotonbenchError("report: name an EXPERIMENT, or pass --readme")
    if args.experiment:
        exp = load_experiment(args.experiment)
        out = make_report(exp, args.results, args.out_dir, tiny=args.tiny, strict=args.strict)
        if out["stale"]:
            print(f"warning: {exp.name}: stale results, the measured code differs from the rows' commit ({out['stale']}); "
                  f"the README says so", file=sys.stderr)
        print(f"{exp.name}: {out['readme']}" + (f" + {len(out['plots'])} plot(s)" if out["plots"] else ""))
    if args.readme:
        changed = update_readme()
        print(f"{README}: results section {'rewritten' if changed else 'already up to date'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m harness.report``): the CLI verb, with its error handling."""
    from harness.cli import main as cli_main
    return cli_main(["report", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
