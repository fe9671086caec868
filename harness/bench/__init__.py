"""``photonbench bench``: run one experiment (a TOML file in ``experiments/``) over its grid.

An experiment reproduces one table or figure of the paper (/work/shared/PAPER.md). Its file::

    [experiment]
    name = "table1"                 # required: [a-z0-9_-]+, names reports/<name>/
    kind = "rays"                   # required: the measure, a key of harness.bench.measure.MEASURES
    description = "..."             # required
    reference = "Section 2, table"  # required: where in the paper
    notes = "..."                   # optional

    [fixed]                         # parameters shared by every row (scalars)
    scene = "conference"
    width = 1024
    trials = 3                      # optional: measure every point 3 times, interleaved

    [[grid]]                        # one or more blocks; each key a non-empty list, the rows
    ray_type = ["primary"]          # of a block are the cartesian product of its lists; the
    strategy = ["local-stack"]      # experiment is the union of its blocks ([grid] = one block)
    layout = ["uber", "split"]

    [[grid]]
    kind = "mitsuba-rays"           # a block may measure another kind (a string, not a list)
    ray_type = ["primary"]

    [tiny]                          # overrides for --tiny (CPU-sized): a scalar replaces the
    scene = "cornell-box"           # [fixed] value and any grid list of that key; a list
    device = "cpu"                  # replaces the grid list of that key

    [report]                        # optional, read by harness.report (see there)
    style = "table"

    [paper]                         # the paper's numbers, read by harness.report
    device = "GeForce 8800 GTX"
    [[paper.results]]
    work = "this paper"
    ray_type = "primary"            # keys that are parameters select the rows it compares with
    fps = 12.0                      # other keys are metrics (fps, seconds, traversal_pct, ...)

A [fixed] or [tiny] key that a block's kind does not take is left out of that block; a key
that no kind of the experiment takes is an error. Block lists override [fixed]. Parameters of
each kind are in :data:`KINDS` (types, required keys, allowed values); strategy names, their
layouts and ``strategy_params`` / ``kd_params`` are checked against the engine's registries.
Every error is one line naming the file, the line and the key.

Each grid point calls ``harness.bench.measure.MEASURES[kind](**params)`` (or the ``measures``
passed to :func:`run_experiment`) and becomes one row (``kernels`` measures: one row per
kernel). ``trials = N`` in [fixed] (default 1; [tiny] or ``--trials`` may override it; not a
parameter of the measures) measures every point N times, interleaved: round 1 runs every
point once, round 2 again, ...; each row carries its ``trial`` (0..N-1), so the report can
show the spread between independent runs of one configuration. Every row carries the
metadata of :data:`META_COLUMNS` (device, versions, the git commit, the date), the
parameters and the measured numbers (nested dicts flattened as ``counters.nodes``). The
commit is ``PHOTONBENCH_GIT_COMMIT`` or git's HEAD; where neither gives one the run is refused
(a row never says "unknown"). After every row the table is rewritten atomically at
``reports/<name>/results.csv`` (``reports/<name>/tiny/results.csv`` with ``--tiny``; or
``--out``), so an interrupted run keeps every finished row, and ``--resume`` skips the
(point, trial) pairs already there (points matched on ``point_key``: the kind and the
parameters except ``repeats`` / ``warmup``; a table without ``trial`` is trial 0; rows that
failed are run again). A measure that raises records ``error`` (one line) and the run goes
on; KeyboardInterrupt stops it.

``--baseline OLD.csv`` (harness.report.baseline) then compares the run's configurations with those
of an older results file and exits 1 when any got slower beyond the noise band or stopped
validating; ``--baseline OLD.csv --against NEW.csv`` compares two files and runs nothing. A
baseline that cannot be used is refused (exit 2) before anything is measured.

Library use::

    from harness.bench import load_experiment, run_experiment
    exp = load_experiment("table1")
    table = run_experiment(exp, tiny=True, out="out/t1.csv", measures={"rays": fake, ...})
"""
from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import importlib.metadata
import itertools
import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from engine.errors import PhotonbenchError, UnknownNameError
from engine.imageio import write_atomic_text
from harness.bench.measure import BUILD_STRUCTURES, RAY_ORDERS

__all__ = [
    "ConfigError", "Param", "KINDS", "META_COLUMNS", "ROOT", "EXPERIMENTS_DIR", "REPORTS_DIR",
    "Experiment", "Point", "load_experiment", "experiment_path", "list_experiments",
    "default_results_path", "run_experiment", "read_results", "add_parser", "run", "main",
]

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENTS_DIR = ROOT / "experiments"
REPORTS_DIR = ROOT / "reports"


class ConfigError(PhotonbenchError):
    """A malformed experiment file; the message is ``FILE:LINE: [table] key: problem``."""


# -- parameters of each kind ------------------------------------------------------------
@dataclass(frozen=True)
class Param:
    types: tuple            # accepted Python types (int excludes bool; float accepts int)
    required: bool = False
    choices: tuple | None = None
    minimum: float | None = None
    help: str = ""


_S, _I, _F, _B, _D = (str,), (int,), (float,), (bool,), (dict,)
_COMMON = {
    "device": Param(_S, help="cpu, cuda:0, ... or best"),
    "repeats": Param(_I, minimum=1, help="timed repetitions (median reported)"),
    "warmup": Param(_I, minimum=0, help="untimed launches first (compilation, caches)"),
}
_IMAGE = {
    "scene": Param(_S, required=True, help="built-in scene name, chairs-N, or a .xml/.py file"),
    "width": Param(_I, required=True, minimum=1),
    "height": Param(_I, required=True, minimum=1),
}
LAYOUTS = ("uber", "split", "multipass")  # checked against engine.layouts when it imports
RAY_TYPES = ("primary", "primary+shadow", "closest", "any")  # closest / any: traversal only (harness.bench.measure)
_RAY_ORDER = Param(_S, choices=RAY_ORDERS, help="closest / any rays: row-major, 8x4 pixel tiles or Morton (Z) order")

KINDS: dict[str, dict[str, Param]] = {
    "rays": {
        **_IMAGE,
        "strategy": Param(_S, required=True, help="traversal algorithm (engine.traversal registry)"),
        "layout": Param(_S, required=True, help="kernel layout (engine.layouts registry)"),
        "ray_type": Param(_S, required=True, choices=RAY_TYPES),
        "strategy_params": Param(_D, help="the strategy's parameters, e.g. {depth = 4}"),
        "layout_params": Param(_D, help="the layout's parameters"),
        "kd_params": Param(_D, help="kd-tree build parameters (engine.accel.kdtree.KdParams)"),
        "leaf_parts": Param(_I, minimum=1, help="split layout: cut the leaf list into n parts"),
        "ray_order": _RAY_ORDER,
        **_COMMON,
    },
    "mitsuba-rays": {
        **_IMAGE,
        "ray_type": Param(_S, required=True, choices=RAY_TYPES),
        "ray_order": _RAY_ORDER,
        **_COMMON,
    },
    "photons": {
        **_IMAGE,
        "photons": Param(_I, required=True, minimum=1, help="photons per pass"),
        "passes": Param(_I, required=True, minimum=1),
        "strategy": Param(_S),
        "layout": Param(_S),
        "photon_index": Param(_S, help="spatial index of the photon map"),
        "photon_groups": Param((str, int, bool), help="coherent (groups of 32 share a direction) or independent"),
        "seed": Param(_I, minimum=0),
        "cell_factor": Param(_F, minimum=0.25, help="photon-index cell edge / gather radius"),
        "cut_factor": Param(_F, minimum=0.0, help="kd-cells: merge subtrees within this many cells (0: tree leaves)"),
        "estimator": Param(_S, help="radiance estimator (engine.photon.estimators): direct-vis (default), nee, "
                                    "final-gather, sppm"),
        "estimator_params": Param(_D, help="the estimator's parameters, e.g. {gather_rays = 16}"),
        "image": Param(_B, help="true: keep the frame as EXR + PNG in images/ beside the results (the report shows it)"),
        "kd_params": Param(_D, help="kd-tree build parameters (engine.accel.kdtree.KdParams)"),
        **{k: v for k, v in _COMMON.items()},
    },
    "kernels": {
        "strategy": Param(_S, required=True),
        "layout": Param(_S, required=True),
        "scene": Param(_S, help="scene the kernels are compiled for (the measure's default: cornell-box)"),
        "ray_type": Param(_S, choices=RAY_TYPES),
        "kd_params": Param(_D, help="kd-tree build parameters (engine.accel.kdtree.KdParams)"),
        "device": _COMMON["device"],
    },
    "build": {
        "scene": _IMAGE["scene"],
        "builder": Param(_S, required=True, choices=BUILD_STRUCTURES,
                         help="kd-cpu / kd-gpu (engine.accel KD_BUILDERS), Warp's wp.Mesh BVH constructors "
                              "or mitsuba (its scene construction)"),
        "kd_params": Param(_D, help="kd-tree build parameters (KdParams, without builder: that is the builder axis)"),
        "compare_cpu": Param(_B, help="kd-gpu: also build the cpu builder's tree and compare SAH costs (default "
                                      "true; false validates by structure alone, for scenes where the numpy "
                                      "build takes minutes)"),
        **_COMMON,
    },
}
# Kinds that trace through a kd-tree: `bench --kd-builder` sets kd_params.builder on their points.
KD_TREE_KINDS = ("rays", "photons", "kernels")

# Parameters that change how precisely a point is timed, not what is measured: not part of
# the key that --resume matches on.
TIMING_ONLY = ("repeats", "warmup")
# Settings of the run itself, in [fixed] (or [tiny]) beside the parameters; not passed to measures.
RUN_KEYS = {"trials": Param(_I, minimum=1, help="independent measurements of every point, interleaved")}

META_COLUMNS = [
    "experiment", "kind", "scene", "triangles", "resolution", "strategy", "layout", "ray_type",
    "photons", "passes", "device_name", "gpu_memory_gb", "warp_version", "mitsuba_version",
    "driver_version", "git_commit", "date", "wall_s", "error", "point_key", "trial",
]
# Read back as text (a driver "550.00" or a commit "1234567" must not turn into numbers).
TEXT_COLUMNS = ("experiment", "kind", "scene", "resolution", "strategy", "layout", "ray_type", "device_name",
                "warp_version", "mitsuba_version", "driver_version", "git_commit", "date", "error", "point_key",
                "device", "photon_index", "photon_groups", "strategy_params", "layout_params", "kd_params", "kernel",
                "estimator", "estimator_params",
                "stage", "name", "builder", "structure_problems")
# Metadata a measure may report (it wins over the runner's fallback).
_MEASURED_META = ("triangles", "device_name", "gpu_memory_gb", "warp_version", "mitsuba_version",
                  "driver_version")

_TOP = {"experiment", "fixed", "grid", "tiny", "report", "paper"}
_EXPERIMENT_KEYS = {"name": True, "kind": True, "description": True, "reference": True, "notes": False}
REPORT_STYLES = ("table", "stages", "scaling", "photons", "kernels", "build")
_REPORT_KEYS = {"style": _S, "metric": _S, "columns": _S, "baseline": _D, "title": _S, "images": (list,)}
_PAPER_KEYS = {"device": _S, "source": _S, "notes": _S, "results": (list,)}
_PAPER_RESULT_TEXT = ("work", "label", "structure", "note", "device")


def _type_name(types: tuple) -> str:
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false",
             dict: "a table", list: "a list"}
    return " or ".join(names.get(t, t.__name__) for t in types)


def _type_ok(value, types: tuple) -> bool:
    for t in types:
        if t is bool and isinstance(value, bool):
            return True
        if t is int and isinstance(value, int) and not isinstance(value, bool):
            return True
        if t is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            return True
        if t not in (bool, int, float) and isinstance(value, t):
            return True
    return False


def _show(value) -> str:
    s = json.dumps(value) if isinstance(value, (str, int, float, bool, list, dict)) else repr(value)
    return s if len(s) <= 60 else s[:57] + "..."


def _scalar(v) -> bool:
    return _type_ok(v, (str, int, float, bool))


# -- locating keys in the file text (for error messages) ---------------------------------
_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\[\]]+?)\s*\]\]?\s*(?:#.*)?$")


def _key_line(text: str, table: str, key: str | None = None, index: int = 0) -> int | None:
    """1-based line of ``key = ...`` inside ``[table]`` (the index-th ``[[table]]``), or of the
    table's header when ``key`` is None or not found; None when neither is in the file."""
    current: tuple[str, int] = ("", 0)
    counts: dict[str, int] = {}
    header = None
    key_re = re.compile(rf'^\s*["\']?{re.escape(key)}["\']?\s*=') if key else None
    for i, line in enumerate(text.splitlines(), 1):
        m = _HEADER.match(line)
        if m and "=" not in line.split("]")[0]:
            name = re.sub(r"[\s\"']", "", m.group(2))
            if m.group(1) == "[[":
                counts[name] = counts.get(name, -1) + 1
                current = (name, counts[name])
            else:
                current = (name, 0)
            if current == (table, index) and header is None:
                header = i
            continue
        if key_re and current == (table, index) and key_re.match(line):
            return i
    return header


@dataclass
class _Where:
    """Where a value came from: table (``fixed``, ``grid``, ``tiny``, ...) and block index."""
    table: str
    index: int = 0
    array: bool = False   # written as [[table]]

    def label(self) -> str:
        if not self.table:
            return "top level"
        if self.array:
            return f"[[{self.table}]] #{self.index + 1}"
        return f"[{self.table}]"


class _Source:
    def __init__(self, path: Path, text: str):
        self.path, self.text = path, text

    def display(self) -> str:
        try:
            rel = os.path.relpath(self.path)
        except ValueError:
            return str(self.path)
        return str(self.path) if rel.startswith("..") else rel

    def error(self, where: _Where | None, key: str | None, problem: str) -> ConfigError:
        line = _key_line(self.text, where.table, key, where.index) if where else None
        loc = f"{self.display()}:{line}" if line else self.display()
        what = f"{where.label()} {key}" if where and key else (where.label() if where else key or "")
        msg = f"{loc}: {what}: {problem}" if what else f"{loc}: {problem}"
        return ConfigError(" ".join(msg.split()))


# -- the experiment ----------------------------------------------------------------------
@dataclass
class Point:
    """One grid point: a kind, its parameters, and where each parameter was set."""
    kind: str
    params: dict[str, Any]
    origin: dict[str, _Where] = field(default_factory=dict, repr=False)
    block: _Where | None = field(default=None, repr=False)

    @property
    def key(self) -> str:
        ident = {"kind": self.kind, **{k: v for k, v in self.params.items() if k not in TIMING_ONLY}}
        return json.dumps(ident, sort_keys=True, separators=(",", ":"))

    def label(self) -> str:
        parts = [self.kind] + [f"{k}={_show(v)}" for k, v in self.params.items()
                               if k not in ("device", "repeats", "warmup", "width", "height")]
        return " ".join(parts)


@dataclass
class _Block:
    kind: str
    axes: dict[str, list]
    where: _Where


@dataclass
class Experiment:
    name: str
    kind: str
    description: str
    reference: str
    notes: str
    path: Path
    fixed: dict[str, Any]
    blocks: list[_Block]
    tiny: dict[str, Any]
    report: dict[str, Any]
    paper: dict[str, Any]
    source: _Source = field(repr=False)
    run_settings: dict[str, Any] = field(default_factory=dict)   # RUN_KEYS from [fixed]
    tiny_settings: dict[str, Any] = field(default_factory=dict)  # RUN_KEYS from [tiny]

    def trials(self, tiny: bool = False) -> int:
        """How many times every point is measured ([fixed] trials, [tiny] trials for --tiny; 1)."""
        if tiny and "trials" in self.tiny_settings:
            return int(self.tiny_settings["trials"])
        return int(self.run_settings.get("trials", 1))

    @property
    def kinds(self) -> list[str]:
        return list(dict.fromkeys(b.kind for b in self.blocks))

    @property
    def grid_keys(self) -> list[str]:
        """Parameters that vary over the grid (the axes of any block), in order."""
        return list(dict.fromkeys(k for b in self.blocks for k, v in b.axes.items()))

    @property
    def paper_results(self) -> list[dict]:
        return list(self.paper.get("results", []))

    @property
    def report_style(self) -> str:
        return self.report.get("style") or {"photons": "photons", "kernels": "kernels", "build": "build"}.get(self.kind,
                                                                                                           "table")

    def points(self, tiny: bool = False, device: str | None = None, repeats: int | None = None,
               kd_builder: str | None = None) -> list[Point]:
        """The grid points in file order (duplicates dropped), with --tiny and --device /
        --repeats applied (the latter two only to kinds that take them), and --kd-builder
        (to the kd_params of the kinds that trace through a kd-tree, KD_TREE_KINDS)."""
        fixed = dict(self.fixed)
        fixed_where = {k: _Where("fixed") for k in fixed}
        blocks = [_Block(b.kind, dict(b.axes), b.where) for b in self.blocks]
        axis_where = [{k: b.where for k in b.axes} for b in blocks]
        if tiny:
            for k, v in self.tiny.items():
                w = _Where("tiny")
                for b, aw in zip(blocks, axis_where):
                    if k in b.axes:
                        b.axes[k] = list(v) if isinstance(v, list) else [v]
                        aw[k] = w
                if not isinstance(v, list):
                    fixed[k], fixed_where[k] = v, w
        out: dict[str, Point] = {}
        for b, aw in zip(blocks, axis_where):
            spec = KINDS[b.kind]
            base = {k: v for k, v in fixed.items() if k in spec and k not in b.axes}
            base_where = {k: fixed_where[k] for k in base}
            names = list(b.axes)
            for combo in itertools.product(*(b.axes[k] for k in names)):
                params = {**base, **dict(zip(names, combo))}
                origin = {**base_where, **{k: aw[k] for k in names}}
                if device is not None and "device" in spec:
                    params["device"], origin["device"] = device, _Where("command line")
                if repeats is not None and "repeats" in spec:
                    params["repeats"], origin["repeats"] = repeats, _Where("command line")
                if kd_builder is not None and b.kind in KD_TREE_KINDS:
                    params["kd_params"] = {**params.get("kd_params", {}), "builder": kd_builder}
                    origin["kd_params"] = _Where("command line")
                p = Point(b.kind, params, origin, b.where)
                out.setdefault(p.key, p)
        return list(out.values())


def list_experiments() -> list[str]:
    return sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.toml"))


def experiment_path(name_or_path: str | os.PathLike) -> Path:
    """A name in experiments/ (``table1``) or a path to a .toml file."""
    s = str(name_or_path)
    if s.endswith(".toml") or os.sep in s or "/" in s:
        p = Path(s)
        if not p.is_file():
            raise PhotonbenchError(f"experiment file not found: {s}")
        return p
    p = EXPERIMENTS_DIR / f"{s}.toml"
    if not p.is_file():
        raise UnknownNameError(f'"{s}": experiment unknown (known: {", ".join(list_experiments()) or "none"})')
    return p


def load_experiment(name_or_path: str | os.PathLike) -> Experiment:
    """Read and validate an experiment; raises :class:`ConfigError` (one line, with the line)."""
    path = experiment_path(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise PhotonbenchError(f"cannot read experiment {path}: {e}") from None
    src = _Source(path, text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = " ".join(str(e).split())
        m = re.search(r"\(at line (\d+)(?:, column \d+)?\)", msg)
        if m:
            line, where = int(m.group(1)), m.group(0)[4:-1]
            if msg.startswith("Unclosed"):  # reported where it noticed; point at the opening
                opened = _unclosed_line("\n".join(text.splitlines()[:line - 1]))
                if opened < line:
                    line, where = opened, f"{where}; opened at line {opened}"
            raise ConfigError(f"{src.display()}:{line}: TOML syntax error: "
                              f"{msg[:m.start()].strip()} ({where})") from None
        if "end of document" in msg:  # e.g. an unclosed array: point at where it was opened
            line = min(_unclosed_line(text), max(1, len(text.splitlines())))
            raise ConfigError(f"{src.display()}:{line}: TOML syntax error: {msg}") from None
        raise ConfigError(f"{src.display()}: TOML syntax error: {msg}") from None
    return _parse(data, src)


def _unclosed_line(text: str) -> int:
    """The line that opened the last bracket or string still open at the end of the text
    (for tomllib's 'Unclosed array (at end of document)'), else the last line."""
    opened: list[int] = []
    lines = text.splitlines() or [""]
    for i, line in enumerate(lines, 1):
        quote = None
        for ch in line:
            if quote:
                if ch == quote:
                    quote = None
            elif ch in "\"'":
                quote = ch
            elif ch == "#":
                break
            elif ch in "[{":
                opened.append(i)
            elif ch in "]}" and opened:
                opened.pop()
        if quote:
            return i
    return opened[-1] if opened else len(lines) + 1


def _parse(data: dict, src: _Source) -> Experiment:
    top = _Where("")
    for k in data:
        if k not in _TOP:
            table_form = _key_line(src.text, "", k) is None  # [k] or [[k]], not a top-level key
            raise src.error(_Where(k, 0, False) if table_form else top, None if table_form else k,
                            f"unknown {'table' if table_form else 'key'} (known tables: {', '.join(sorted(_TOP))})")
    for k in _TOP - {"grid", "paper"}:
        if k in data and not isinstance(data[k], dict):
            raise src.error(top, k, f"must be a table [{k}], got {_show(data[k])}")

    # [experiment]
    w = _Where("experiment")
    if "experiment" not in data:
        raise src.error(None, None, "missing required table [experiment] (name, kind, description, reference)")
    e = data["experiment"]
    for k, v in e.items():
        if k not in _EXPERIMENT_KEYS:
            raise src.error(w, k, f"unknown key (known: {', '.join(_EXPERIMENT_KEYS)})")
        if not isinstance(v, str):
            raise src.error(w, k, f"expected a string, got {_show(v)}")
    for k, req in _EXPERIMENT_KEYS.items():
        if req and k not in e:
            raise src.error(w, None, f"missing required key '{k}'")
    if not re.fullmatch(r"[a-z0-9][a-z0-9_-]*", e["name"]):
        raise src.error(w, "name", f"must match [a-z0-9][a-z0-9_-]* (it names reports/<name>/), got {_show(e['name'])}")
    if e["kind"] not in KINDS:
        raise src.error(w, "kind", f'"{e["kind"]}": kind unknown (known: {", ".join(KINDS)})')

    # [[grid]] blocks
    raw = data.get("grid", {})
    if isinstance(raw, dict):
        raw_blocks, array = [raw], False
    elif isinstance(raw, list) and all(isinstance(b, dict) for b in raw):
        raw_blocks, array = raw, True
    else:
        raise src.error(top, "grid", "must be a table [grid] or tables [[grid]]")
    if not raw_blocks:
        raw_blocks = [{}]
    blocks = []
    for i, rb in enumerate(raw_blocks):
        bw = _Where("grid", i, array)
        kind = rb.get("kind", e["kind"])
        if not isinstance(kind, str):
            raise src.error(bw, "kind", f"expected a string (one kind per block), got {_show(kind)}")
        if kind not in KINDS:
            raise src.error(bw, "kind", f'"{kind}": kind unknown (known: {", ".join(KINDS)})')
        spec = KINDS[kind]
        axes = {}
        for k, v in rb.items():
            if k == "kind":
                continue
            if k in RUN_KEYS:
                raise src.error(bw, k, f"{k} is a setting of the whole run, not a grid axis: put it in [fixed]")
            if k not in spec:
                raise src.error(bw, k, f"unknown parameter for kind {kind} (known: {', '.join(spec)})")
            if not isinstance(v, list):
                raise src.error(bw, k, f"expected a list of values (the grid's axis), got {_show(v)}")
            if not v:
                raise src.error(bw, k, "empty list (a grid axis needs at least one value)")
            for item in v:
                _check_param(src, bw, kind, k, item)
            axes[k] = v
        blocks.append(_Block(kind, axes, bw))
    kinds = list(dict.fromkeys(b.kind for b in blocks))
    known_any = {k for kd in kinds for k in KINDS[kd]}

    # [fixed] and [tiny]
    fixed = dict(data.get("fixed", {}))
    run_opts, tiny_run = {}, {}
    for k, v in list(fixed.items()):
        if k in RUN_KEYS:
            _check_run_key(src, _Where("fixed"), k, v)
            run_opts[k] = fixed.pop(k)
    for k, v in fixed.items():
        fw = _Where("fixed")
        if k not in known_any:
            raise src.error(fw, k, f"unknown parameter for kind(s) {', '.join(kinds)} (known: {', '.join(sorted(known_any))})")
        if isinstance(v, list):
            raise src.error(fw, k, "a list in [fixed] (lists that vary go in [grid])")
        for kd in kinds:
            if k in KINDS[kd]:
                _check_param(src, fw, kd, k, v)
    tiny = dict(data.get("tiny", {}))
    tw = _Where("tiny")
    for k, v in list(tiny.items()):
        if k in RUN_KEYS:
            _check_run_key(src, tw, k, v)
            tiny_run[k] = tiny.pop(k)
    for k, v in tiny.items():
        if k not in known_any:
            raise src.error(tw, k, f"unknown parameter for kind(s) {', '.join(kinds)} (known: {', '.join(sorted(known_any))})")
        values = v if isinstance(v, list) else [v]
        if isinstance(v, list):
            if not v:
                raise src.error(tw, k, "empty list")
            if not any(k in b.axes for b in blocks):
                raise src.error(tw, k, "a list, but this key is not a grid axis (give one value)")
            if k in fixed:
                raise src.error(tw, k, "a list, but this key is set in [fixed] (give one value)")
        for item in values:
            for kd in kinds:
                if k in KINDS[kd]:
                    _check_param(src, tw, kd, k, item)

    # [report]
    report = data.get("report", {})
    rw = _Where("report")
    for k, v in report.items():
        if k not in _REPORT_KEYS:
            raise src.error(rw, k, f"unknown key (known: {', '.join(_REPORT_KEYS)})")
        if not _type_ok(v, _REPORT_KEYS[k]):
            raise src.error(rw, k, f"expected {_type_name(_REPORT_KEYS[k])}, got {_show(v)}")
    if "style" in report and report["style"] not in REPORT_STYLES:
        raise src.error(rw, "style", f'"{report["style"]}": report style unknown (known: {", ".join(REPORT_STYLES)})')
    for k, v in report.get("baseline", {}).items():
        if not _scalar(v):
            raise src.error(rw, "baseline", f"{k}: expected a scalar, got {_show(v)}")
    for i, im in enumerate(report.get("images", [])):  # [[report.images]]: file (beside the README), caption
        iw = _Where("report.images", i, True)
        if not isinstance(im, dict) or set(im) - {"file", "caption"} or not isinstance(im.get("file"), str):
            raise src.error(iw, "file", f"expected a table with file (a path) and caption, got {_show(im)}")

    # [paper]
    paper = data.get("paper", {})
    if not isinstance(paper, dict):
        raise src.error(top, "paper", f"must be a table [paper], got {_show(paper)}")
    pw = _Where("paper")
    for k, v in paper.items():
        if k not in _PAPER_KEYS:
            raise src.error(pw, k, f"unknown key (known: {', '.join(_PAPER_KEYS)}; numbers go in [[paper.results]])")
        if not _type_ok(v, _PAPER_KEYS[k]):
            raise src.error(pw, k, f"expected {_type_name(_PAPER_KEYS[k])}, got {_show(v)}")
    for i, r in enumerate(paper.get("results", [])):
        prw = _Where("paper.results", i, True)
        if not isinstance(r, dict):
            raise src.error(pw, "results", "must be tables [[paper.results]]")
        if not isinstance(r.get("work"), str):
            raise src.error(prw, "work" if "work" in r else None,
                            "missing or non-string 'work' (e.g. \"this paper\" or \"[2]\")")
        for k, v in r.items():
            if not _scalar(v):
                raise src.error(prw, k, f"expected a scalar, got {_show(v)}")
            if k in _PAPER_RESULT_TEXT and not isinstance(v, str):
                raise src.error(prw, k, f"expected a string, got {_show(v)}")

    exp = Experiment(name=e["name"], kind=e["kind"], description=e["description"],
                     reference=e["reference"], notes=e.get("notes", ""), path=src.path,
                     fixed=fixed, blocks=blocks, tiny=tiny, report=report, paper=paper, source=src,
                     run_settings=run_opts, tiny_settings=tiny_run)
    # Expand both the full and the tiny grid now, so a bad combination fails at load time.
    for tiny_mode in (False, True):
        for p in exp.points(tiny=tiny_mode):
            _check_point(src, exp, p)
    return exp


def _check_run_key(src: _Source, where: _Where, key: str, value):
    spec = RUN_KEYS[key]
    if isinstance(value, list):
        raise src.error(where, key, f"expected {_type_name(spec.types)} (one value for the whole run), got a list")
    _check_value(src, where, key, spec, value)


def _check_param(src: _Source, where: _Where, kind: str, key: str, value):
    _check_value(src, where, key, KINDS[kind][key], value)


def _check_value(src: _Source, where: _Where, key: str, spec: Param, value):
    """One value against its Param: type, choices, minimum, scalars inside a dict."""
    if not _type_ok(value, spec.types):
        raise src.error(where, key, f"expected {_type_name(spec.types)}, got {_show(value)}")
    if spec.choices is not None and value not in spec.choices:
        raise src.error(where, key, f'"{value}": {key} unknown (known: {", ".join(spec.choices)})')
    if spec.minimum is not None and value < spec.minimum:
        raise src.error(where, key, f"must be >= {spec.minimum:g}, got {_show(value)}")
    if isinstance(value, dict):
        for k, v in value.items():
            if not _type_ok(v, (str, int, float, bool)):
                raise src.error(where, key, f"{k}: expected a scalar, got {_show(v)}")


def _registries():
    """The engine's strategy registry and kd-tree parameters, or None when the engine cannot
    be imported here (then names are checked by the measure, at run time)."""
    try:
        from engine.accel.kdtree import KdParams
        from engine.traversal import STRATEGIES
    except Exception:  # an engine module mid-edit must not stop configs from loading
        return None
    try:
        from engine.layouts import LAYOUTS as layouts
    except Exception:
        layouts = None
    return STRATEGIES, KdParams, layouts


def _check_point(src: _Source, exp: Experiment, p: Point):
    spec = KINDS[p.kind]
    for k, prm in spec.items():
        if prm.required and k not in p.params:
            raise src.error(p.block, None, f"kind {p.kind}: missing required parameter '{k}' "
                            "(set it in [fixed] or as a grid list)")
    scene = p.params.get("scene")
    if isinstance(scene, str) and not re.search(r"\.(xml|py)$", scene) and "/" not in scene:
        try:
            from engine import scenes
            known = scenes.names()
            if scene not in known and not scenes.parametric(scene):
                raise src.error(p.origin.get("scene"), "scene",
                                f'"{scene}": scene unknown (known: {", ".join(known)}, chairs-N, or a .xml/.py file)')
        except ImportError:
            pass
    reg = _registries()
    strategies, kd_params, layouts = reg if reg is not None else (None, None, None)
    layout = p.params.get("layout")
    if layout is not None:
        known = sorted(layouts) if layouts else list(LAYOUTS)
        if layout not in known:
            raise src.error(p.origin.get("layout"), "layout", f'"{layout}": layout unknown (known: {", ".join(known)})')
        if layouts and "layout_params" in p.params:
            try:
                layouts[layout].Params.from_params(dict(p.params["layout_params"]))
            except (TypeError, ValueError) as e:
                raise src.error(p.origin.get("layout_params"), "layout_params", f"layout {layout}: {e}") from None
    if reg is None:
        return
    name = p.params.get("strategy")
    if name is not None:
        if name not in strategies:
            raise src.error(p.origin.get("strategy"), "strategy",
                            f'"{name}": strategy unknown (known: {", ".join(sorted(strategies))})')
        cls = strategies[name]
        if layout is not None and layout not in cls.layouts:
            raise src.error(p.origin.get("layout"), "layout",
                            f"strategy {name} runs only in layout(s) {', '.join(cls.layouts)}, not {layout} "
                            "(put it in its own [[grid]] block)")
        try:
            cls.Params.from_params(dict(p.params.get("strategy_params") or {}))
        except (TypeError, ValueError) as e:
            raise src.error(p.origin.get("strategy_params") or p.origin.get("strategy"),
                            "strategy_params" if "strategy_params" in p.params else "strategy",
                            f"strategy {name}: {e}") from None
    elif "strategy_params" in p.params:
        raise src.error(p.origin.get("strategy_params"), "strategy_params", "given without a strategy")
    if "kd_params" in p.params:
        try:
            kd_params.from_params(dict(p.params["kd_params"]))
        except (TypeError, ValueError) as e:
            raise src.error(p.origin.get("kd_params"), "kd_params", str(e)) from None
        if p.kind == "build" and "builder" in p.params["kd_params"]:
            raise src.error(p.origin.get("kd_params"), "kd_params",
                            "kind build: give the kd-tree builder as the builder axis (kd-cpu, kd-gpu)")
    _check_estimator(src, p)
    if "leaf_parts" in p.params and p.params["leaf_parts"] != 1 and p.params.get("layout") != "split":
        raise src.error(p.origin.get("leaf_parts"), "leaf_parts",
                        f"leaf_parts = {p.params['leaf_parts']} needs layout split (got {p.params.get('layout')})")


def _check_estimator(src: _Source, p: Point):
    """estimator / estimator_params of a photons point against the estimator registry."""
    name = p.params.get("estimator")
    if name is None:
        if "estimator_params" in p.params:
            raise src.error(p.origin.get("estimator_params"), "estimator_params", "given without an estimator")
        return
    try:
        from engine.photon.estimators import ESTIMATORS, estimator_params
    except Exception:  # an engine module mid-edit must not stop configs from loading
        return
    if name not in ESTIMATORS:
        raise src.error(p.origin.get("estimator"), "estimator",
                        f'"{name}": estimator unknown (known: {", ".join(sorted(ESTIMATORS))})')
    try:
        estimator_params(name, dict(p.params.get("estimator_params") or {}))
    except (TypeError, ValueError) as e:
        raise src.error(p.origin.get("estimator_params") or p.origin.get("estimator"),
                        "estimator_params" if "estimator_params" in p.params else "estimator", str(e)) from None


# -- running -----------------------------------------------------------------------------
def default_results_path(exp: Experiment, tiny: bool = False) -> Path:
    d = REPORTS_DIR / exp.name
    return (d / "tiny" if tiny else d) / "results.csv"


def git_commit(required: bool = True) -> str | None:
    """The commit of the code that runs: PHOTONBENCH_GIT_COMMIT where it is set (the GPU machine
    runs a copy that is not a checkout: harness/gpu_host/gpu_bench.sh documents passing it along), else
    git's HEAD of the project. Where neither tells one, raises (a row never says "unknown"), or
    with ``required=False`` returns None."""
    env = os.environ.get("PHOTONBENCH_GIT_COMMIT", "").strip()
    if env and env.lower() != "unknown":
        return env
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                           text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        r = None
    if r is not None and r.returncode == 0 and r.stdout.strip():
        return r.stdout.strip()
    if not required:
        return None
    raise PhotonbenchError("cannot tell the git commit of this code (no git checkout here): set "
                           "PHOTONBENCH_GIT_COMMIT to the commit it was copied from, e.g. "
                           "PHOTONBENCH_GIT_COMMIT=$(git rev-parse --short HEAD)")


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _driver_version() -> str:
    """The CUDA driver's version as Warp sees it (the fallback where a measure reports none)."""
    try:
        import warp as wp
        if wp.get_cuda_device_count() == 0:
            return "none (no CUDA device)"
        return ".".join(map(str, wp.get_cuda_driver_version()))
    except Exception:  # Warp missing or too old to tell: the measure may still report it
        return "not reported"


def _environment() -> dict:
    """Provenance every row carries (a measure's own values win): the commit (or a refusal),
    the library versions and the driver."""
    return {"git_commit": git_commit(), "warp_version": _version("warp-lang"),
            "mitsuba_version": _version("mitsuba"), "driver_version": _driver_version()}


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


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


def _rows_for(exp: Experiment, p: Point, measured: dict | None, error: str | None,
              env: dict, wall_s: float, trial: int = 0) -> list[dict]:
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
            if k in _MEASURED_META:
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
            from harness.bench.measure import MEASURES as measures  # lazy: the lead's module
        except ImportError as e:
            raise PhotonbenchError(f"cannot import harness.bench.measure ({e}); no measures to run") from None
    missing = [k for k in exp.kinds if k not in measures]
    if missing:
        raise PhotonbenchError(f"no measure for kind(s) {', '.join(missing)} "
                               f"(measures known: {', '.join(sorted(measures)) or 'none'})")
    return measures


def _with_image_path(p, out: Path) -> dict:
    """The point's parameters; `image = true` becomes the path images/<point>.exr beside the
    results (the row records it relative to the project, see _relative_images)."""
    params = dict(p.params)
    if params.get("image") is not True:
        params.pop("image", None)
        return params
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", "_".join(str(v) for k, v in p.params.items()
                                                 if k not in ("device", "repeats", "warmup", "image", "seed")))
    params["image"] = str((out.parent / "images" / f"{slug.strip('_')[:150]}.exr").resolve())
    return params


def _relative_images(measured: dict | None) -> dict | None:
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
                   cluster: str | None = None, kd_builder: str | None = None):
    """Run every (grid point, trial) not yet done; returns the whole results table (DataFrame).

    Trials are interleaved: every point's trial 0, then every point's trial 1, ... The CSV is
    rewritten atomically after every point. Without ``resume`` an existing results file is an
    error unless ``overwrite``. ``trials`` overrides the experiment's. ``cluster``: a Ray address
    (harness.bench.cluster): the points run there as tasks and their rows are written as they finish.
    ``kd_builder``: the kd-tree builder of every point that traces (cpu, gpu, auto).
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
    points = exp.points(tiny=tiny, device=device, repeats=repeats, kd_builder=kd_builder)
    measures_given = measures is not None
    measures = _resolve_measures(exp, measures)
    env = _environment()  # refuses (one line) before anything runs when no commit can be told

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
                measured = _relative_images(fn(**_with_image_path(p, out)))
            except KeyboardInterrupt:
                raise
            except Exception as e:  # one failing point is recorded and the run goes on
                error = _one_line(e)
            rows = _rows_for(exp, p, measured, error, env, time.perf_counter() - t0, trial)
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


def _preload(points: list, log: Callable[[str], None] | None = None):
    """Compile the kernels of the points to run in parallel first, where their kind has a
    preload (harness.bench.measure.PRELOADS); a failure here is left to the points themselves."""
    import harness.bench.measure
    t0 = time.perf_counter()
    n = 0
    for kind, fn in getattr(harness.bench.measure, "PRELOADS", {}).items():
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
        jobs = [((trial, p), p.kind, _with_image_path(p, out)) for trial, p in todo]
        bar = tqdm(total=len(jobs), desc=exp.name, unit="pt", disable=None if progress else True, file=sys.stderr)
        try:
            for (trial, p), res in cluster.run_points(jobs, measures, bar):
                wenv = res["env"] or {**env, "git_commit": None}
                rows = _rows_for(exp, p, _relative_images(res["measured"]), res["error"], wenv, res["wall_s"], trial)
                new_rows.extend(rows)
                write_atomic_text(out, table().to_csv(index=False))
        finally:
            bar.close()
    result = table()
    if not out.exists():
        write_atomic_text(out, result.to_csv(index=False))
    return result


# -- CLI ---------------------------------------------------------------------------------
def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``bench EXPERIMENT [--tiny] [--resume] [--overwrite] [--out CSV] [--device D]
    [--repeats N] [--list] [--baseline OLD.csv]`` and ``bench --baseline OLD.csv --against NEW.csv``."""
    p = subparsers.add_parser(
        "bench", help="run an experiment (experiments/<name>.toml) over its grid -> results.csv",
        description="Run an experiment's grid of measurements. Rows go to reports/<name>/results.csv "
                    "(rewritten atomically after every row); see `report` for the tables and plots.")
    p.add_argument("experiment", metavar="EXPERIMENT", nargs="?",
                   help=f"a name in experiments/ ({', '.join(list_experiments()) or 'none yet'}) or a .toml path")
    p.add_argument("--tiny", action="store_true",
                   help="use the experiment's [tiny] overrides (small scenes, CPU, 1 repeat); "
                        "default output reports/<name>/tiny/results.csv")
    p.add_argument("--resume", action="store_true", help="keep the rows already in the results file, run the rest")
    p.add_argument("--overwrite", action="store_true", help="start again even if the results file exists")
    p.add_argument("--out", metavar="CSV", default=None, help="results file (default reports/<name>/results.csv)")
    p.add_argument("--device", default=None, help="override the device of every row (cpu, cuda:0, best)")
    p.add_argument("--repeats", type=int, default=None, help="override the timed repetitions of every row")
    p.add_argument("--trials", type=int, default=None,
                   help="override the experiment's trials (every point measured N times, interleaved)")
    p.add_argument("--kd-builder", default=None, metavar="cpu|gpu",
                   help="who builds the kd-trees of every point that traces (kinds rays, photons, kernels): cpu "
                        "(numpy), gpu (Warp kernels on the point's device) or auto (gpu on CUDA, else cpu); "
                        "sets kd_params.builder, so it is part of the points' keys")
    p.add_argument("--list", action="store_true", help="print the grid points and exit (nothing is measured)")
    p.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="run the points as Ray tasks: local (a Ray instance on this host), auto, ray://HOST:PORT "
                        "or HOST:PORT (see README, 'Running on a Ray cluster')")
    p.add_argument("--baseline", metavar="OLD.csv", default=None,
                   help="after the run, compare every configuration with OLD.csv (a results file): exit 1 when "
                        "one got slower beyond the noise band (min-max over trials, or p10-p90 of one trial) or "
                        "validated there and fails now; checked before anything is measured")
    p.add_argument("--against", metavar="NEW.csv", default=None,
                   help="with --baseline and no EXPERIMENT: compare NEW.csv with OLD.csv, run nothing")
    p.set_defaults(func=run)
    return p


def _baseline_first(args: argparse.Namespace):
    """--baseline / --against checked and the baseline read before anything runs (None without one)."""
    baseline, against = getattr(args, "baseline", None), getattr(args, "against", None)
    if baseline is None and against is None:
        return None
    if baseline is None:
        raise PhotonbenchError("--against NEW.csv needs --baseline OLD.csv, the file to compare it with")
    if against is not None and args.experiment:
        raise PhotonbenchError("--against compares two existing files: give no EXPERIMENT (or leave out --against "
                               "to run the experiment and compare its results)")
    if against is None and not args.experiment:
        raise PhotonbenchError("--baseline needs an EXPERIMENT to run, or --against NEW.csv to compare with")
    from harness.report.baseline import read_table
    return read_table(baseline, "--baseline")


def _baseline_verdict(args: argparse.Namespace, old, new, new_name: str) -> int:
    from harness.report.baseline import compare_tables, print_report
    verdicts, info = compare_tables(old, new)
    return print_report(verdicts, info, old_name=str(args.baseline), new_name=new_name)


def run(args: argparse.Namespace) -> int:
    old = _baseline_first(args)
    if old is not None and args.against is not None:
        from harness.report.baseline import read_table
        return _baseline_verdict(args, old, read_table(args.against, "--against", required=False), str(args.against))
    if not args.experiment:
        for name in list_experiments():
            print(name)
        return 0
    if args.resume and args.overwrite:
        raise PhotonbenchError("--resume and --overwrite exclude each other")
    exp = load_experiment(args.experiment)
    if args.list:
        n = args.trials if args.trials is not None else exp.trials(args.tiny)
        for p in exp.points(tiny=args.tiny, device=args.device, repeats=args.repeats, kd_builder=args.kd_builder):
            print(p.label() + (f" x {n} trials" if n > 1 else ""))
        return 0
    table = run_experiment(exp, tiny=args.tiny, out=args.out, resume=args.resume, overwrite=args.overwrite,
                           device=args.device, repeats=args.repeats, trials=args.trials,
                           log=lambda s: print(s, file=sys.stderr), cluster=args.cluster,
                           kd_builder=args.kd_builder)
    out = Path(args.out) if args.out else default_results_path(exp, args.tiny)
    errors = int(table["error"].notna().sum()) if "error" in table.columns else 0
    print(f"{exp.name}: {len(table)} rows ({errors} with errors) -> {out}")
    if old is not None:
        return _baseline_verdict(args, old, table, str(out))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m harness.bench``): the CLI verb, with its error handling."""
    from harness.cli import main as cli_main
    return cli_main(["bench", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
