"""``make_report``: an experiment's ``README.md`` and plots from its ``results.csv`` and TOML.

Reads ``reports/<name>/results.csv`` (``--tiny``: ``reports/<name>/tiny/results.csv``; or
``--results CSV``) and the experiment's TOML (its ``[paper]`` numbers and ``[report]``
settings) and writes into ``reports/<name>/`` (or ``--out-dir``) a ``README.md`` and PNG plots.
The ``[report] style`` picks one of :data:`STYLES` (the default follows the kind). Every report
also lists the environment (GPU, memory, Warp / Mitsuba / driver versions, git commit, dates),
the rows that failed or lack validation with every validation column, the rows that failed with
their ``error``, the paper's numbers as given, and any images the results reference (columns
whose name contains ``image``, holding .png paths or .exr paths with a .png beside).
"""
from __future__ import annotations

import math
import os
from pathlib import Path

from engine.errors import PhotonbenchError
from engine.imageio import write_atomic_text
from harness.bench import REPORTS_DIR, ROOT, Experiment, default_results_path, read_results
from harness.report import build, kernels, photons, scaling, stages, table
from harness.report.fmt import fmt_range, fmt_value, md_table
from harness.report.quantities import as_float, is_missing, validation_columns, validation_state
from harness.report.rows import config_label, prepare_rows, trial_of
from harness.report.staleness import provenance, provenance_lines, provenance_summary


ENV_COLUMNS = ("device_name", "gpu_memory_gb", "warp_version", "mitsuba_version", "driver_version")
# The report styles by their [report] style name (the experiment schema's REPORT_STYLES lists the same);
# each returns (the README's lines of its results, the plots it wrote).
STYLES = {"table": table.style, "stages": stages.style, "scaling": scaling.style,
          "photons": photons.style, "kernels": kernels.style, "build": build.style}


def default_report_dir(exp: Experiment, tiny: bool = False) -> Path:
    return REPORTS_DIR / exp.name / "tiny" if tiny else REPORTS_DIR / exp.name


def _images(rows: list[dict], out_dir: Path) -> list[str]:
    lines = []
    for r in rows:
        for k, v in r.items():
            if "image" not in k or not isinstance(v, str):
                continue
            p = Path(v)
            if not p.is_absolute():  # the bench records it relative to the project
                p = ROOT / p
            if p.suffix.lower() == ".exr":
                p = p.with_suffix(".png")
            if p.suffix.lower() not in (".png", ".jpg", ".jpeg") or not p.is_file():
                continue
            try:
                rel = os.path.relpath(p.resolve(), out_dir.resolve())
            except ValueError:
                rel = str(p.resolve())
            what = (f", {fmt_value(r.get('photons'))} photons x {fmt_value(r.get('passes'))} passes, {r.get('photon_groups')}"
                    if not is_missing(r.get("photons")) else "")
            lines += [f"**{config_label(r)}**, {r.get('scene', '')}{what}:", "", f"![{k}]({rel})", ""]
    return lines


def _what(r) -> str:
    """What a row measured beyond its configuration: the ray type, or photons x passes with
    the photon groups and index settings."""
    if not is_missing(r.get("ray_type")):
        return str(r["ray_type"])
    if is_missing(r.get("photons")):
        return ""
    extra = [str(r.get(k)) if k in ("photon_groups", "photon_index", "estimator") else f"{k} {fmt_value(r.get(k))}"
             for k in ("photon_groups", "photon_index", "cell_factor", "cut_factor", "estimator")
             if not is_missing(r.get(k))]
    return f"{fmt_value(r.get('photons'))} × {fmt_value(r.get('passes'))}" + "".join(f", {e}" for e in extra)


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
        L += md_table(["configuration", "scene", "ray type / photons", *vcols],
                      [[config_label(r), r.get("scene"), _what(r), *[r.get(c) for c in vcols]] for r in failed])
    if unchecked:
        L += ["## Not validated", "",
              "These rows say validated but carry no evidence of a check (no mismatch or validation column): "
              "their measure compared nothing. Their numbers are shown in parentheses with ?, and ratios with "
              "them only in the columns marked unvalidated.", ""]
        L += md_table(["configuration", "scene", "ray type / photons", "validated"],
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
            L.append(f"*Trials: {fmt_range(lo, n)} per configuration, interleaved. A value is the median over "
                     "trials with the min–max of the per-trial values in parentheses; a ratio between two "
                     "configurations whose ranges overlap is marked ≈ (within noise): it is not a difference.*")
    states = {validation_state(r) for r in ok}
    if states - {"ok"}:
        L.append("*(value) ✗: the row failed validation; (value) ?: the row was not validated. Neither gets a "
                 "plain ratio.*")
    return [*L, ""] if L else []


def _trials_text(rows: list[dict]) -> str:
    n = len({trial_of(r) for r in rows})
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
        cfgs = {str(r.get("point_key")) if not is_missing(r.get("point_key")) else i for i, r in enumerate(failed)}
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
        t = as_float(r.get("trial"))
        return 0 if math.isnan(t) else int(t)  # a table from before trials: trial 0
    have = {(str(r.get("point_key")), trial(r)) for r in rows if not is_missing(r.get("point_key"))}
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
    rows, failed, ok = prepare_rows(df)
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
        vals = [str(v) for v in dict.fromkeys(r.get(c) for r in rows) if not is_missing(v)]
        if vals:
            env.append([c.replace("_", " "), ", ".join(vals)])
    if rows:
        env.append(["git commit", ", ".join(f"{p['commit']}" + (f" ({p['rows']} rows)" if len(prov) > 1 else "")
                                            for p in prov)])
    dates = sorted(str(r["date"]) for r in rows if not is_missing(r.get("date")))
    if dates:
        env.append(["date (UTC)", dates[0] if dates[0] == dates[-1] else f"{dates[0]} … {dates[-1]}"])
    if exp.paper.get("device"):
        env.append(["the paper's hardware", exp.paper["device"]])
    if env:
        L += ["## Environment", ""] + md_table(["", "value"], env)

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
        L += md_table(["configuration", "scene", "ray type / photons", *(["trial"] if "trial" in df.columns else []),
                       "error"],
                      [[config_label(r), r.get("scene"), _what(r), *([trial_of(r)] if "trial" in df.columns else []),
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
            L += md_table(cols, [[p.get(c, "") for c in cols] for p in exp.paper_results])

    readme = write_atomic_text(out_dir / "README.md", "\n".join(L).rstrip() + "\n")
    return {"readme": readme, "plots": pngs, "stale": stale}
