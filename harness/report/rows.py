"""The rows of a results table as a report reads them: one per configuration (trials merged,
kernel rows as distinct variants), labelled, and matched with the paper's numbers.

A paper result (``[[paper.results]]``) applies to our rows that agree with it on every key
that is a parameter name (``scene``, ``ray_type``, ``photons``, ``layout``, ...) or ``stage``
/ ``kernel``; its other numeric keys are metrics. ``work = "this paper"`` is the paper's own
number; other works are peers.
"""
from __future__ import annotations

import json
import math

import numpy as np

from harness.bench import KINDS, Experiment
from harness.report.fmt import fmt_value
from harness.report.quantities import (as_float, is_missing, is_number, same_value, validation_columns,
                                       validation_state)


THIS_PAPER = "this paper"
MATCH_KEYS = {k for spec in KINDS.values() for k in spec} | {"stage", "kernel"}
# Counts: shown as integers even where a missing value made the CSV column float.
INT_COLUMNS = ("triangles", "rays", "shadow_rays", "photons", "passes", "photons_stored", "leaf_parts", "mismatches",
               "shadow_mismatches", "ties", "misses_vs_reference", "overflows", "registers", "local_bytes",
               "shared_bytes", "repeats", "warmup", "width", "height", "seed", "trial", "kd_nodes")
NO_COMMIT = ("", "unknown", "nan", "none")
KERNEL_VALUES = ("registers", "local_bytes", "shared_bytes", "occupancy")


def _int_columns(r: dict) -> dict:
    for k in INT_COLUMNS:
        f = as_float(r.get(k))
        if not math.isnan(f) and f.is_integer():
            r[k] = int(f)
    return r


def _records(df) -> list[dict]:
    return [_int_columns(r) for r in df.to_dict("records")]


def commit_of(r) -> str:
    c = r.get("git_commit")
    return "unknown" if is_missing(c) or str(c).strip().lower() in NO_COMMIT else str(c).strip()


def trial_of(r) -> int:
    t = as_float(r.get("trial"))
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
        key = ("row", i) if is_missing(pk) else ("pt", str(pk))
        groups.setdefault(key, []).append(r)
    out = []
    for g in groups.values():
        g = sorted(g, key=trial_of)
        states = [validation_state(r) for r in g]
        commits = list(dict.fromkeys(commit_of(r) for r in g))
        a = dict(g[-1])
        a["_trials"], a["_spread"], a["_commits"] = len(g), {}, commits
        if len(g) > 1:
            vcols = set(validation_columns(a))
            cols = [c for c in dict.fromkeys(k for r in g for k in r) if not c.startswith("_") and c != "trial"]
            for c in cols:
                vals = [r.get(c) for r in g]
                if not any(is_number(v) for v in vals):
                    continue
                fin = [float(v) for v in vals if is_number(v) and not math.isnan(float(v))]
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


def kernel_name(r) -> str:
    for k in ("kernel", "name"):
        if not is_missing(r.get(k)):
            return str(r[k])
    return "?"


def _distinct_kernels(rows: list[dict]) -> list[dict]:
    """Every distinct (configuration, kernel, registers / local / shared / occupancy) row once:
    two variants of one kernel name (e.g. 62 and 56 registers) are both kept; rows that are
    identical merge, ``instances`` counting them (within one point and trial)."""
    seen: dict = {}
    counts: dict = {}
    for r in rows:
        cfg = str(r.get("point_key")) if not is_missing(r.get("point_key")) else \
            "|".join(str(r.get(k)) for k in ("strategy", "layout", "scene", "ray_type"))
        vals = tuple(None if is_missing(r.get(k)) else (as_float(r.get(k)) if is_number(r.get(k)) else str(r.get(k)))
                     for k in KERNEL_VALUES)
        key = (cfg, kernel_name(r), vals)
        if key not in seen:
            seen[key] = {**r, "_trials": 1, "_spread": {}, "_commits": [commit_of(r)]}
        counts[(key, trial_of(r))] = counts.get((key, trial_of(r)), 0) + 1
    out = []
    for key, r in seen.items():
        r["instances"] = max(n for (k, _), n in counts.items() if k == key)
        out.append(r)
    return out


def _wall_rates(r: dict) -> dict:
    """A rays row's rates by the host clock (wall_fps, wall_mrays_per_s) from its wall_median_ms,
    as fps and mrays_per_s are from median_ms; per trial, so trials merge them like the others."""
    w, n = as_float(r.get("wall_median_ms")), as_float(r.get("rays"))
    if r.get("kind") in ("rays", "mitsuba-rays") and w > 0:
        r["wall_fps"] = 1e3 / w
        if n > 0:
            r["wall_mrays_per_s"] = n / w / 1e3
    return r


def prepare_rows(df) -> tuple[list[dict], list[dict], list[dict]]:
    """(raw rows, failed rows, configurations): the rows of the table, those with an error, and
    the successful ones merged over trials (kernel rows: distinct variants)."""
    rows = [_wall_rates(r) for r in _records(_dedupe(df))]
    failed = [r for r in rows if not is_missing(r.get("error"))]
    good = [r for r in rows if is_missing(r.get("error"))]
    kern = [r for r in good if not is_missing(r.get("kernel")) or not is_missing(r.get("name"))]
    other = [r for r in good if is_missing(r.get("kernel")) and is_missing(r.get("name"))]
    return rows, failed, aggregate_trials(other) + _distinct_kernels(kern)


def params_of(row, key="strategy_params") -> dict:
    v = row.get(key)
    if is_missing(v) or v in ("", "{}"):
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
        return build_label(row)
    if row.get("kind") == "mitsuba-rays":
        dev = str(row.get("device_name") or row.get("device") or "")
        return "Mitsuba 3 (OptiX)" if "cuda" in dev.lower() or "nvidia" in dev.lower() or "h100" in dev.lower() \
            else "Mitsuba 3 (ray_intersect_preliminary)"
    s = str(row.get("strategy")) if not is_missing(row.get("strategy")) else str(row.get("kind", "?"))
    sp = params_of(row)
    if sp and params:
        s += "[" + ", ".join(f"{k}={v}" for k, v in sp.items()) + "]"
    kp = params_of(row, "kd_params")
    if kp and params:
        s += " kd[" + ", ".join(f"{k}={v}" for k, v in kp.items()) + "]"
    lay = params_of(row, "layout_params") if params else {}
    if not is_missing(row.get("layout")) and omit != "layout":
        s += f" / {row['layout']}"
        if lay:
            s += "[" + ", ".join(f"{k}={v}" for k, v in lay.items()) + "]"
    elif lay:
        s += " layout[" + ", ".join(f"{k}={v}" for k, v in lay.items()) + "]"
    order = row.get("ray_order")
    if params and not is_missing(order) and order not in ("", "tiles"):
        s += f", {order} order"
    lp = as_float(row.get("leaf_parts"))
    if not math.isnan(lp) and lp != 1:
        s += f", {int(lp)} leaf parts"
    return s


def build_label(r) -> str:
    kp = params_of(r, "kd_params")
    return str(r.get("builder")) + (" kd[" + ", ".join(f"{k}={v}" for k, v in kp.items()) + "]" if kp else "")


def paper_matches(prow: dict, row) -> bool:
    for k, v in prow.items():
        if k in MATCH_KEYS and not same_value(row.get(k), v):
            return False
    return True


def paper_value(exp: Experiment, row, metric: str, work: str = THIS_PAPER):
    for p in exp.paper_results:
        if p.get("work") == work and metric in p and paper_matches(p, row):
            return p[metric], p
    return None, None


def paper_shown(p: dict | None, metric: str) -> str:
    if p is None:
        return "–"
    s = fmt_value(p[metric])
    return f"~{s}" if p.get("approx") else s


def several_commits(ok: list[dict]) -> bool:
    return len({c for r in ok for c in r.get("_commits", [commit_of(r)])}) > 1


def commit_cell(r) -> str:
    return ", ".join(r.get("_commits", [commit_of(r)]))


def state_cell(r) -> str:
    st = validation_state(r)
    return {"ok": "yes", "failed": "✗ no", "unchecked": "? not checked"}[st]
