"""Running an experiment: every (grid point, trial) measured, one row each (``kernels``
measures: one row per kernel), the table rewritten atomically after every row.

Each grid point calls ``harness.bench.measures.MEASURES[kind](**params)`` (or the ``measures``
passed to :func:`run_experiment`). ``trials = N`` in [fixed] (default 1; [tiny] or ``--trials``
may override it; not a parameter of the measures) measures every point N times, interleaved:
round 1 runs every point once, round 2 again, ...; each row carries its ``trial`` (0..N-1), so
the report can show the spread between independent runs of one configuration. Every row carries
the metadata of :data:`META_COLUMNS` (device, versions, the git commit, the date: from
harness.provenance), the parameters and the measured numbers (nested dicts flattened as
``counters.nodes``). Where no commit can be told the run is refused (a row never says
"unknown"). After every row the table is rewritten atomically at ``reports/<name>/results.csv``
(``reports/<name>/tiny/results.csv`` with ``--tiny``; or ``--out``), so an interrupted run keeps
every finished row, and ``--resume`` skips the (point, trial) pairs already there (points
matched on ``point_key``: the kind and the parameters except ``repeats`` / ``warmup``; a table
without ``trial`` is trial 0; rows that failed are run again). A measure that raises records
``error`` (one line) and the run goes on; KeyboardInterrupt stops it. ``cluster``: the points
run as Ray tasks (harness.bench.cluster), each row with the environment of its worker.
``defines`` (``bench --define NAME=VALUE``): an XML scene's ``$name`` values, given to every
point (its parameter ``defines``, part of its key; the rows' ``defines`` column, JSON, empty
without) and by the measures to every scene load, ours and Mitsuba's. Before anything is
measured each scene of the points to run that is an XML file (with defines: every scene) is
loaded once with them, so a parameter without a value, a define the scene has no parameter for
or a define on a scene that is no XML file stops the run in one line with no results written.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import inspect
import json
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Callable

from engine.errors import PhotonbenchError
from engine.imageio import write_atomic_text
from harness.bench.experiment import ROOT, Experiment, Point, default_results_path
from harness.provenance import one_line, run_environment

__all__ = ["META_COLUMNS", "TEXT_COLUMNS", "MEASURED_META", "run_experiment", "read_results", "rows_for",
           "relative_images", "with_image_path"]

META_COLUMNS = [
    "experiment", "kind", "scene", "defines", "triangles", "resolution", "strategy", "layout", "ray_type",
    "photons", "passes", "device_name", "gpu_memory_gb", "warp_version", "mitsuba_version",
    "driver_version", "git_commit", "date", "wall_s", "error", "point_key", "trial",
]
# Read back as text (a driver "550.00" or a commit "1234567" must not turn into numbers).
TEXT_COLUMNS = ("experiment", "kind", "scene", "defines", "resolution", "strategy", "layout", "ray_type", "device_name",
                "warp_version", "mitsuba_version", "driver_version", "git_commit", "date", "error", "point_key",
                "device", "photon_index", "photon_groups", "strategy_params", "layout_params", "kd_params", "kernel",
                "estimator", "estimator_params",
                "stage", "name", "builder", "structure_problems")
# Metadata a measure may report (it wins over the runner's fallback).
MEASURED_META = ("triangles", "device_name", "gpu_memory_gb", "warp_version", "mitsuba_version",
                 "driver_version")


def _cell(v):
    """A parameter or measured value as a CSV cell: dicts and lists as JSON, the rest as is."""
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, sort_keys=True, default=str)
    if hasattr(v, "item") and callable(v.item):  # numpy scalar
        try:
            return v.item()
        except (TypeError, ValueError):
            return str(v)
    return v


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = _cell(v)
    return out


def rows_for(exp: Experiment, p: Point, measured: dict | None, error: str | None,
             env: dict, wall_s: float, trial: int = 0) -> list[dict]:
    """The rows of one measured (point, trial): metadata, parameters and the measured numbers
    (one row per kernel where the measure reports `kernels`); a failed point is one row with its error."""
    prm = p.params
    base: dict[str, Any] = {c: None for c in META_COLUMNS}
    base.update({
        "experiment": exp.name, "kind": p.kind, "scene": prm.get("scene"), "strategy": prm.get("strategy"),
        "layout": prm.get("layout"), "ray_type": prm.get("ray_type"), "photons": prm.get("photons"),
        "passes": prm.get("passes"), "device_name": prm.get("device"),
        "resolution": f"{prm['width']}x{prm['height']}" if "width" in prm and "height" in prm else None,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "wall_s": round(wall_s, 6), "error": error, "point_key": p.key, "trial": int(trial), **env,
    })
    for k, v in prm.items():
        base[k] = _cell(v)
    if error is not None or measured is None:
        return [base]
    if not isinstance(measured, dict):
        base["error"] = f"TypeError: measure for {p.kind} returned {type(measured).__name__}, not a dict"
        return [base]
    measured = dict(measured)
    kernels = measured.pop("kernels", None)
    flat = _flatten(measured)

    def merge(row: dict, values: dict):
        for k, v in values.items():
            if k in MEASURED_META:
                if v is not None and v != "" and not (isinstance(v, float) and math.isnan(v)):
                    row[k] = v
            elif k == "trial":
                row["trial_measured"] = v
            elif k in prm or k in META_COLUMNS:
                if _cell(prm.get(k, row.get(k))) != v:
                    row[f"{k}_measured"] = v
            else:
                row[k] = v

    row = dict(base)
    merge(row, flat)
    if kernels is None:
        return [row]
    if not isinstance(kernels, (list, tuple)) or not all(isinstance(x, dict) for x in kernels):
        row["error"] = "TypeError: 'kernels' must be a list of dicts"
        return [row]
    if not kernels:
        row["error"] = "the measure reported no kernels"
        return [row]
    rows = []
    for kern in kernels:
        r = dict(row)
        merge(r, _flatten(kern))
        rows.append(r)
    return rows


def read_results(path: str | os.PathLike):
    """The results table of a run (pandas DataFrame)."""
    import pandas as pd
    p = Path(path)
    if not p.is_file():
        raise PhotonbenchError(f"no results at {p} (run `photonbench bench` first)")
    try:
        return pd.read_csv(p, dtype={c: str for c in TEXT_COLUMNS})
    except (ValueError, pd.errors.ParserError) as e:
        raise PhotonbenchError(f"cannot read results {p}: {' '.join(str(e).split())}") from None


def _resolve_measures(exp: Experiment, measures: dict | None) -> dict:
    if measures is None:
        try:
            from harness.bench.measures import MEASURES as measures  # lazy: numpy, Warp, Mitsuba
        except ImportError as e:
            raise PhotonbenchError(f"cannot import harness.bench.measures ({e}); no measures to run") from None
    missing = [k for k in exp.kinds if k not in measures]
    if missing:
        raise PhotonbenchError(f"no measure for kind(s) {', '.join(missing)} "
                               f"(measures known: {', '.join(sorted(measures)) or 'none'})")
    return measures


def with_image_path(p, out: Path) -> dict:
    """The point's parameters; `image = true` becomes the path images/<point>.exr beside the
    results (the row records it relative to the project, see relative_images)."""
    params = dict(p.params)
    if params.get("image") is not True:
        params.pop("image", None)
        return params
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", "_".join(str(v) for k, v in p.params.items()
                                                 if k not in ("device", "repeats", "warmup", "image", "seed")))
    params["image"] = str((out.parent / "images" / f"{slug.strip('_')[:150]}.exr").resolve())
    return params


def relative_images(measured: dict | None) -> dict | None:
    """Image paths inside the project are recorded relative to it: the table stays valid on
    another machine (the GPU one writes them, the report is made here)."""
    for k, v in (measured or {}).items():
        if "image" in k and isinstance(v, str) and os.path.isabs(v):
            with contextlib.suppress(ValueError):
                measured[k] = str(Path(v).resolve().relative_to(ROOT))
    return measured


def run_experiment(exp: Experiment, *, tiny: bool = False, out: str | os.PathLike | None = None,
                   resume: bool = False, overwrite: bool = False, device: str | None = None,
                   repeats: int | None = None, measures: dict[str, Callable[..., dict]] | None = None,
                   progress: bool = True, log: Callable[[str], None] | None = None, trials: int | None = None,
                   cluster: str | None = None, kd_builder: str | None = None,
                   defines: dict[str, str] | None = None):
    """Run every (grid point, trial) not yet done; returns the whole results table (DataFrame).

    Trials are interleaved: every point's trial 0, then every point's trial 1, ... The CSV is
    rewritten atomically after every point. Without ``resume`` an existing results file is an
    error unless ``overwrite``. ``trials`` overrides the experiment's. ``cluster``: a Ray address
    (harness.bench.cluster): the points run there as tasks and their rows are written as they finish.
    ``kd_builder``: the kd-tree builder of every point that traces (cpu, gpu, auto).
    ``defines``: an XML scene's ``$name`` values for every point (bench --define; the module's
    docstring says how they are checked before anything runs).
    """
    import pandas as pd
    from tqdm import tqdm

    out = Path(out) if out is not None else default_results_path(exp, tiny)
    if out.suffix.lower() != ".csv":
        raise PhotonbenchError(f"--out {out}: expected a .csv file")
    if repeats is not None and repeats < 1:
        raise PhotonbenchError(f"--repeats must be >= 1 (got {repeats})")
    if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int) or trials < 1):
        raise PhotonbenchError(f"--trials must be an integer >= 1 (got {trials})")
    n_trials = trials if trials is not None else exp.trials(tiny)
    if kd_builder is not None:
        from engine.accel import KdParams
        KdParams(builder=kd_builder)  # an unknown name: one line listing the known ones
    points = exp.points(tiny=tiny, device=device, repeats=repeats, kd_builder=kd_builder, defines=defines)
    measures_given = measures is not None
    measures = _resolve_measures(exp, measures)
    env = run_environment()  # refuses (one line) before anything runs when no commit can be told

    existing = None
    if out.exists():
        if resume:
            existing = read_results(out)
            if "point_key" not in existing.columns:
                raise PhotonbenchError(f"{out} is not a bench results table (no point_key column)")
            others = set(existing["experiment"].dropna().astype(str)) - {exp.name}
            if others:
                raise PhotonbenchError(f"{out} holds results of experiment(s) {', '.join(sorted(others))}, not {exp.name}")
        elif not overwrite:
            raise PhotonbenchError(f"{out} exists: pass --resume to finish it or --overwrite to start again")
    done: set[tuple[str, int]] = set()
    if existing is not None:
        if "trial" not in existing.columns:  # a table from before trials: every row is trial 0
            existing["trial"] = 0
        existing["trial"] = pd.to_numeric(existing["trial"], errors="coerce").fillna(0).astype(int)
        ok = existing["error"].isna() if "error" in existing.columns else pd.Series(True, index=existing.index)
        pairs = list(zip(existing["point_key"].astype(str), existing["trial"]))
        done = {pt for pt, good in zip(pairs, ok) if good}
        todo_pairs = {(p.key, t) for t in range(n_trials) for p in points}
        # failed rows of (point, trial) pairs that will run again are replaced by the new attempt
        existing = existing[[good or pt not in todo_pairs for pt, good in zip(pairs, ok)]].reset_index(drop=True)
    todo = [(t, p) for t in range(n_trials) for p in points if (p.key, t) not in done]
    _check_scenes([p for _, p in todo], measures)  # before a row is written
    total = len(points) * n_trials
    summary = (f"{exp.name}: {len(points)} points x {n_trials} trial(s), {total - len(todo)} already done, "
               f"{len(todo)} to run -> {out}")
    if log and cluster is None:  # on a cluster: once it has passed its checks
        log(summary)

    new_rows: list[dict] = []

    def table():
        new = pd.DataFrame(new_rows)
        if existing is None or existing.empty:
            return new
        return pd.concat([existing, new], ignore_index=True) if not new.empty else existing

    if cluster is not None:
        return _run_on_cluster(exp, cluster, todo, measures if measures_given else None, out, env, new_rows,
                               table, progress, lambda: log and log(summary))

    if not measures_given:
        _preload([p for _, p in todo], log)
    bar = tqdm(todo, desc=exp.name, unit="pt", disable=None if progress else True, file=sys.stderr)
    try:
        for trial, p in bar:
            bar.set_postfix_str((f"trial {trial} " if n_trials > 1 else "") + p.label()[:60], refresh=False)
            fn = measures[p.kind]
            t0 = time.perf_counter()
            measured, error = None, None
            try:
                measured = relative_images(fn(**with_image_path(p, out)))
            except KeyboardInterrupt:
                raise
            except Exception as e:  # one failing point is recorded and the run goes on
                error = one_line(e)
            rows = rows_for(exp, p, measured, error, env, time.perf_counter() - t0, trial)
            for r in rows:
                if r.get("driver_version") not in (None, "", "unknown"):
                    env["driver_version"] = r["driver_version"]
            new_rows.extend(rows)
            write_atomic_text(out, table().to_csv(index=False))
    finally:
        bar.close()
    result = table()
    if not out.exists():  # nothing to run and no file yet: still leave an (empty) table
        write_atomic_text(out, result.to_csv(index=False))
    return result


def _scene_of(p: Point, fn) -> str | None:
    """The scene a point's measure loads: its `scene`, else the measure's default (kernels)."""
    if p.params.get("scene") is not None:
        return p.params["scene"]
    try:
        par = inspect.signature(fn).parameters.get("scene")
    except (TypeError, ValueError):
        return None
    return par.default if par is not None and isinstance(par.default, str) else None


def _check_scenes(points: list, measures: dict):
    """Each XML scene of the points (with defines: each scene) loaded once, at its first point's
    film size, with the point's defines (frames.cached_scene: the measures find it there, and
    in the on-disk scene cache): a scene parameter without a value, a define the scene does not
    use or one given for a scene that is no XML file (load_scene refuses those, built-in scenes
    included) raises its one-line SceneError before anything is measured."""
    seen = set()
    for p in points:
        scene, defines = _scene_of(p, measures.get(p.kind)), p.params.get("defines") or {}
        if not isinstance(scene, str) or (not defines and Path(scene).suffix.lower() != ".xml"):
            continue
        if (scene, tuple(sorted(defines.items()))) in seen:
            continue
        seen.add((scene, tuple(sorted(defines.items()))))
        from harness.bench import frames
        frames.cached_scene(*frames.scene_key(scene, p.params.get("width"), p.params.get("height"), defines))


def _preload(points: list, log: Callable[[str], None] | None = None):
    """Compile the kernels of the points to run in parallel first, where their kind has a
    preload (harness.bench.measures.PRELOADS); a failure here is left to the points themselves."""
    try:
        from harness.bench.measures import PRELOADS
    except ImportError:  # measures without preloads (a test's stand-in)
        return
    t0 = time.perf_counter()
    n = 0
    for kind, fn in PRELOADS.items():
        params = [dict(p.params) for p in points if p.kind == kind]
        if params:
            with contextlib.suppress(Exception):
                n += fn(params)
    if n and log:
        log(f"compiled {n} kernel modules in parallel in {time.perf_counter() - t0:.1f} s")


def _run_on_cluster(exp: Experiment, address: str, todo: list, measures: dict | None, out: Path, env: dict,
                    new_rows: list, table: Callable, progress: bool, announce: Callable):
    """run_experiment's points as Ray tasks (harness.bench.cluster); every row carries the environment
    of the worker that measured it. Nothing is written before the cluster has passed its checks."""
    from tqdm import tqdm

    from harness.bench import cluster
    devices = sorted({str(p.params.get("device")) for _, p in todo if str(p.params.get("device", "")).startswith("cuda")})
    with cluster.connect(address, need_gpu=bool(devices), device=", ".join(devices)):
        announce()
        jobs = [((trial, p), p.kind, with_image_path(p, out)) for trial, p in todo]
        bar = tqdm(total=len(jobs), desc=exp.name, unit="pt", disable=None if progress else True, file=sys.stderr)
        try:
            for (trial, p), res in cluster.run_points(jobs, measures, bar):
                wenv = res["env"] or {**env, "git_commit": None}
                rows = rows_for(exp, p, relative_images(res["measured"]), res["error"], wenv, res["wall_s"], trial)
                new_rows.extend(rows)
                write_atomic_text(out, table().to_csv(index=False))
        finally:
            bar.close()
    result = table()
    if not out.exists():
        write_atomic_text(out, result.to_csv(index=False))
    return result

