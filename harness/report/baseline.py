"""``bench --baseline OLD.csv``: did any configuration get slower, beyond the noise, or stop validating?

Compares a results table (``NEW``: the run that ``bench EXPERIMENT`` just made, or a file
given with ``--against NEW.csv``) with an older one, configuration by configuration, for a
CI that wants an exit code.

* A configuration is a ``point_key`` (the kind and the parameters except ``repeats`` /
  ``warmup``), the key the report merges trials on; environment columns (date, commit,
  device and library versions) are not part of it. Rows of one (point_key, trial) that a
  resumed run left twice count once (the last), as in the report.
* Its time is the median over its trials of the kind's time column (:data:`TIME_METRIC`:
  ``median_ms`` for rays and mitsuba-rays, ``total_ms`` for photons, ``build_ms`` for build);
  rows of other kinds (kernels) are skipped.
* Its range (the noise band): with several trials, the min–max of the per-trial times (the
  report's rule); with one trial, the p10–p90 of that row's timed repeats (``p10_ms`` /
  ``p90_ms``); where a row has no percentiles (photons rows record ``min_ms`` and the median
  only), ``min_ms``–median. Two ranges that overlap are within noise
  (:func:`harness.report.within_noise`, the one overlap test).
* Only validated configurations are timed: every trial ``validated`` true and none with an
  ``error``. A configuration *got worse* when, validated in OLD, it is slower in NEW with
  ranges apart, or it fails validation (``validated`` false) or errors in NEW (a regression of
  correctness). One whose range is unknown is listed but does not fail; so are
  configurations present in one file only, and those not validated in OLD.

:func:`compare_tables` returns the verdicts, :func:`print_report` prints the table of the
configurations that got worse and a summary line and returns the exit code (1 when any got
worse, else 0). :func:`read_table` refuses (one line, :class:`PhotonbenchError`) a missing or
unreadable file, or one without the columns a comparison needs.
"""
from __future__ import annotations

import json
import math
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path

from engine.errors import PhotonbenchError

__all__ = ["TIME_METRIC", "Config", "Verdict", "read_table", "configurations", "compare_tables", "print_report"]

TIME_METRIC = {"rays": "median_ms", "mitsuba-rays": "median_ms", "photons": "total_ms", "build": "build_ms"}
# Parameters left out of a configuration's label: how it was timed, not what.
_UNLABELLED = ("kind", "repeats", "warmup")


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or (isinstance(v, str) and not v.strip())


def _num(v) -> float:
    if _missing(v) or isinstance(v, bool):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _validated(v) -> bool | None:
    """A ``validated`` cell as True / False / None (not recorded), across CSV round trips."""
    if _missing(v):
        return None
    s = str(v).strip().lower()
    return True if s in ("true", "1", "1.0", "yes") else False if s in ("false", "0", "0.0", "no") else None


def read_table(path: str | os.PathLike, flag: str = "--baseline", required: bool = True):
    """A results table (DataFrame) for a comparison; refuses a missing or unreadable file, or one
    without ``kind`` / ``point_key``, with one line naming ``flag``. With ``required`` (the
    baseline) also one without ``validated``, without rows of a timed kind, or without the time
    column of a kind it holds; a new table may lack them (every row of it failed)."""
    import pandas as pd

    from harness.bench import TEXT_COLUMNS
    p = Path(path)
    if not p.is_file():
        raise PhotonbenchError(f"{flag} {p}: no such file")
    try:
        df = pd.read_csv(p, dtype={c: str for c in TEXT_COLUMNS})
    except (OSError, ValueError, pd.errors.ParserError) as e:  # EmptyDataError, bad bytes are ValueErrors
        raise PhotonbenchError(f"{flag} {p}: cannot read it as a results table "
                               f"({' '.join(str(e).split()) or type(e).__name__})") from None
    need = [c for c in ("kind", "point_key") + (("validated",) if required else ()) if c not in df.columns]
    if need:
        raise PhotonbenchError(f"{flag} {p}: not a bench results table (no column {', '.join(need)})")
    if not required:
        return df
    kinds = [k for k in TIME_METRIC if (df["kind"].astype(str) == k).any()]
    if not kinds:
        raise PhotonbenchError(f"{flag} {p}: no rows of kind {', '.join(TIME_METRIC)}: nothing timed to compare with")
    need = [f"{TIME_METRIC[k]} (kind {k})" for k in kinds if TIME_METRIC[k] not in df.columns]
    if need:
        raise PhotonbenchError(f"{flag} {p}: no column {', '.join(need)}")
    return df


@dataclass
class Config:
    """One configuration of a table, merged over its trials."""
    key: str
    kind: str
    state: str                 # ok | failed (validated false) | error (the measure raised) | unchecked
    value: float = math.nan    # the time (ms): median over trials
    lo: float = math.nan       # its range (see the module doc); NaN: unknown
    hi: float = math.nan
    trials: int = 0
    error: str = ""
    params: dict = field(default_factory=dict)

    @property
    def metric(self) -> str:
        return TIME_METRIC[self.kind]

    def shown(self) -> str:
        if math.isnan(self.value):
            return "–"
        if math.isnan(self.lo) or math.isnan(self.hi):
            return f"{self.value:.4g}"
        return f"{self.value:.4g} ({self.lo:.4g}–{self.hi:.4g})"


def _params(key: str) -> dict:
    try:
        d = json.loads(key)
        return d if isinstance(d, dict) else {}
    except (TypeError, ValueError):
        return {}


def configurations(df) -> tuple[dict[str, Config], int]:
    """``{point_key: Config}`` of the timed kinds, and how many rows of other kinds were skipped."""
    if df is None or df.empty or "kind" not in df.columns or "point_key" not in df.columns:
        return {}, 0 if df is None else len(df)
    rows = df.to_dict("records")
    timed = [r for r in rows if str(r.get("kind")) in TIME_METRIC and not _missing(r.get("point_key"))]
    last: dict[tuple[str, int], dict] = {}   # the last row of each (point, trial), as the report's _dedupe
    for r in timed:
        t = _num(r.get("trial"))
        last[(str(r["point_key"]), 0 if math.isnan(t) else int(t))] = r
    groups: dict[str, list[dict]] = {}
    for (key, _), r in sorted(last.items(), key=lambda kv: kv[0][1]):
        groups.setdefault(key, []).append(r)
    out = {}
    for key, g in groups.items():
        kind = str(g[0]["kind"])
        col = TIME_METRIC[kind]
        errors = [str(r["error"]) for r in g if not _missing(r.get("error"))]
        marks = [_validated(r.get("validated")) for r in g]
        state = "error" if errors else "failed" if False in marks else "ok" if all(marks) else "unchecked"
        c = Config(key, kind, state, trials=len(g), error=errors[0] if errors else "", params=_params(key))
        times = sorted(x for x in (_num(r.get(col)) for r in g) if not math.isnan(x))
        if times:
            c.value = statistics.median(times)
            if len(g) > 1:
                c.lo, c.hi = times[0], times[-1]
            else:
                r = g[0]
                lo, hi = _num(r.get("p10_ms")), _num(r.get("p90_ms"))
                if math.isnan(lo) or math.isnan(hi):
                    lo, hi = _num(r.get("min_ms")), c.value
                if not (math.isnan(lo) or math.isnan(hi)):  # the median inside its own range
                    c.lo, c.hi = min(lo, c.value), max(hi, c.value)
        out[key] = c
    return out, len(rows) - len(timed)


@dataclass
class Verdict:
    key: str
    outcome: str     # slower | failed | error | faster | within-noise | spread-unknown | only-old | only-new
                     # | not-compared
    old: Config | None
    new: Config | None
    why: str = ""

    @property
    def worse(self) -> bool:
        return self.outcome in ("slower", "failed", "error")

    @property
    def ratio(self) -> float:
        if self.old is None or self.new is None or not self.old.value:
            return math.nan
        return self.new.value / self.old.value


def compare_tables(old_df, new_df) -> tuple[list[Verdict], dict]:
    """One :class:`Verdict` per configuration of either table (OLD's order, then NEW's), and
    ``{"skipped_old", "skipped_new"}`` (rows of untimed kinds left out) and ``{"devices_old",
    "devices_new"}`` (the device names of the timed rows)."""
    from harness.report.quantities import Q, within_noise
    old, skipped_old = configurations(old_df)
    new, skipped_new = configurations(new_df)
    verdicts = []
    for key in list(old) + [k for k in new if k not in old]:
        o, n = old.get(key), new.get(key)
        if n is None:
            verdicts.append(Verdict(key, "only-old", o, None))
        elif o is None:
            verdicts.append(Verdict(key, "only-new", None, n))
        elif o.state != "ok" or math.isnan(o.value):
            why = "no time" if o.state == "ok" else {"failed": "failed validation", "error": "failed to run",
                                                      "unchecked": "not validated"}[o.state]
            verdicts.append(Verdict(key, "not-compared", o, n, f"{why} in OLD"))
        elif n.state == "failed":
            verdicts.append(Verdict(key, "failed", o, n, "validated in OLD, fails validation now"))
        elif n.state == "error":
            verdicts.append(Verdict(key, "error", o, n, f"validated in OLD, fails to run now: {n.error[:80]}"))
        elif n.state == "unchecked" or math.isnan(n.value):
            why = "no time now" if n.state == "ok" else "not validated now"
            verdicts.append(Verdict(key, "not-compared", o, n, why))
        else:
            noise = within_noise(Q(o.value, o.lo, o.hi), Q(n.value, n.lo, n.hi))
            if noise is None:
                outcome, why = "spread-unknown", "a range is unknown: not judged"
            elif noise:
                outcome, why = "within-noise", ""
            elif n.value > o.value:
                outcome, why = "slower", "slower, ranges apart"
            else:
                outcome, why = "faster", ""
            verdicts.append(Verdict(key, outcome, o, n, why))
    return verdicts, {"skipped_old": skipped_old, "skipped_new": skipped_new,
                      "devices_old": _devices(old_df), "devices_new": _devices(new_df)}


def _devices(df) -> list[str]:
    """The device names of a table's timed rows: times from different GPUs are no baseline."""
    if df is None or "device_name" not in getattr(df, "columns", ()) or "kind" not in df.columns:
        return []
    names = df.loc[df["kind"].astype(str).isin(list(TIME_METRIC)), "device_name"]
    return sorted({str(x) for x in names if not _missing(x)})


def _labels(verdicts: list[Verdict]) -> tuple[dict[str, str], str]:
    """Short labels: the kind and the parameters that are not the same in every configuration;
    those that are, once, as the common part."""
    params = {v.key: (v.old or v.new).params for v in verdicts}
    common = {}
    if len(params) > 1:
        first = next(iter(params.values()))
        common = {k: x for k, x in first.items() if k not in _UNLABELLED
                  and all(k in p and p[k] == x for p in params.values())}

    def show(p: dict, skip=common) -> str:
        return " ".join(f"{k}={json.dumps(x, separators=(',', ':')) if isinstance(x, (dict, list)) else x}"
                        for k, x in sorted(p.items(), key=lambda kv: kv[0] != "scene")  # the scene first
                        if k not in _UNLABELLED and k not in skip)
    labels = {v.key: " ".join(filter(None, [(v.old or v.new).kind, show(params[v.key])])) for v in verdicts}
    return labels, show(common, skip=())


def print_report(verdicts: list[Verdict], info: dict | None = None, old_name: str = "OLD",
                 new_name: str = "NEW", out=None) -> int:
    """The configurations that got worse (a table: old, new, new/old, why), those in one file
    only, and a summary line; returns the exit code: 1 when any got worse, else 0."""
    import sys

    import pandas as pd
    out = out or sys.stdout
    info = info or {}
    labels, common = _labels(verdicts)
    worse = [v for v in verdicts if v.worse]
    count = {k: sum(v.outcome == k for v in verdicts) for k in
             ("slower", "failed", "error", "faster", "within-noise", "spread-unknown", "only-old", "only-new",
              "not-compared")}
    print(f"baseline: {old_name} (old) against {new_name} (new); times in ms, median (range)"
          + (f"; every configuration: {common}" if common else ""), file=out)
    if info.get("devices_old") and info.get("devices_new") and info["devices_old"] != info["devices_new"]:
        print(f"  note: measured on {', '.join(info['devices_old'])} in {old_name} but on "
              f"{', '.join(info['devices_new'])} in {new_name}: the times compare different devices", file=out)
    if worse:
        table = pd.DataFrame([{
            "configuration": labels[v.key], "metric": v.old.metric, "old": v.old.shown(), "new": v.new.shown(),
            "new/old": f"{v.ratio:.2f}" if not math.isnan(v.ratio) else "–", "why": v.why} for v in worse])
        left = {c: (lambda w: (lambda x: f"{x:<{w}}"))(int(table[c].str.len().max())) for c in ("configuration", "why")}
        print("got worse:", file=out)
        text = table.to_string(index=False, justify="left", formatters=left)
        print("\n".join(line.rstrip() for line in text.splitlines()), file=out)
    for outcome, what in (("spread-unknown", "range unknown (not judged)"),
                          ("not-compared", "not compared"), ("only-old", f"only in {old_name}"),
                          ("only-new", f"only in {new_name}")):
        for v in verdicts:
            if v.outcome == outcome:
                tail = f" ({v.why})" if v.why and outcome == "not-compared" else \
                    f" ({v.old.shown()} -> {v.new.shown()} ms)" if outcome == "spread-unknown" else ""
                print(f"  {what}: {labels[v.key]}{tail}", file=out)
    compared = count["slower"] + count["failed"] + count["error"] + count["faster"] + count["within-noise"] \
        + count["spread-unknown"]
    skipped = info.get("skipped_old", 0) + info.get("skipped_new", 0)
    rest = (f"; {count['only-old']} only in {old_name}, {count['only-new']} only in {new_name}, "
            f"{count['not-compared']} not compared" + (f", {skipped} rows of untimed kinds skipped" if skipped else ""))
    if worse:
        print(f"baseline: {len(worse)} of {compared} configurations got worse beyond the noise band "
              f"({count['slower']} slower, {count['failed'] + count['error']} no longer validated){rest}: failed",
              file=out)
        return 1
    print(f"baseline: none of {compared} configurations got worse beyond the noise band "
          f"({count['within-noise']} within noise, {count['faster']} faster, "
          f"{count['spread-unknown']} with a range unknown){rest}", file=out)
    return 0
