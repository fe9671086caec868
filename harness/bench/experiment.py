"""An experiment: one TOML file in experiments/ that reproduces one table or figure of the paper
(/work/shared/PAPER.md), read into an :class:`Experiment` whose :meth:`Experiment.points` are
the grid points the runner measures. Its file (the models of harness.bench.schema say what each
table may hold)::

    [experiment]
    name = "table1"                 # required: [a-z0-9_-]+, names reports/<name>/
    kind = "rays"                   # required: the measure, a key of harness.bench.measures.MEASURES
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

A [fixed] or [tiny] key that a block's kind does not take is left out of that block; a key that
no kind of the experiment takes is an error. Block lists override [fixed]. The experiment's
points are the union of its blocks' in file order (duplicates dropped). Both grids (full and
--tiny) are expanded and every point checked when the file is loaded, so a bad combination
fails at once; every error is one line naming the file, the line and the key.
"""
from __future__ import annotations

import itertools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine.errors import PhotonbenchError, UnknownNameError
from harness.bench.schema import (KD_TREE_KINDS, KINDS, TIMING_ONLY, Block, Source, Where, check_file, check_point,
                                  read_toml, show)

__all__ = ["ROOT", "EXPERIMENTS_DIR", "REPORTS_DIR", "Point", "Experiment", "list_experiments", "experiment_path",
           "load_experiment", "default_results_path"]

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENTS_DIR = ROOT / "experiments"
REPORTS_DIR = ROOT / "reports"


@dataclass
class Point:
    """One grid point: a kind, its parameters, and where each parameter was set."""
    kind: str
    params: dict[str, Any]
    origin: dict[str, Where] = field(default_factory=dict, repr=False)
    block: Where | None = field(default=None, repr=False)

    @property
    def key(self) -> str:
        """The point's identity (what --resume matches on): the kind and the parameters except TIMING_ONLY."""
        ident = {"kind": self.kind, **{k: v for k, v in self.params.items() if k not in TIMING_ONLY}}
        return json.dumps(ident, sort_keys=True, separators=(",", ":"))

    def label(self) -> str:
        parts = [self.kind] + [f"{k}={show(v)}" for k, v in self.params.items()
                               if k not in ("device", "repeats", "warmup", "width", "height")]
        return " ".join(parts)


@dataclass
class Experiment:
    name: str
    kind: str
    description: str
    reference: str
    notes: str
    path: Path
    fixed: dict[str, Any]
    blocks: list[Block]
    tiny: dict[str, Any]
    report: dict[str, Any]
    paper: dict[str, Any]
    source: Source = field(repr=False)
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
               kd_builder: str | None = None, defines: dict[str, str] | None = None) -> list[Point]:
        """The grid points in file order (duplicates dropped), with --tiny and --device /
        --repeats applied (the latter two only to kinds that take them), --kd-builder
        (to the kd_params of the kinds that trace through a kd-tree, KD_TREE_KINDS) and --define
        (`defines`, an XML scene's `$name` values: the parameter `defines` of every point, part of
        its key; none given, the points and their keys are those of a run without)."""
        fixed = dict(self.fixed)
        fixed_where = {k: Where("fixed") for k in fixed}
        blocks = [Block(b.kind, dict(b.axes), b.where) for b in self.blocks]
        axis_where = [{k: b.where for k in b.axes} for b in blocks]
        if tiny:
            for k, v in self.tiny.items():
                w = Where("tiny")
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
                    params["device"], origin["device"] = device, Where("command line")
                if repeats is not None and "repeats" in spec:
                    params["repeats"], origin["repeats"] = repeats, Where("command line")
                if kd_builder is not None and b.kind in KD_TREE_KINDS:
                    params["kd_params"] = {**params.get("kd_params", {}), "builder": kd_builder}
                    origin["kd_params"] = Where("command line")
                if defines:
                    params["defines"], origin["defines"] = dict(defines), Where("command line")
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
    """Read and validate an experiment; raises harness.bench.schema.ConfigError (one line, with the line)."""
    data, src = read_toml(experiment_path(name_or_path))
    spec = check_file(data, src)
    e = spec.experiment
    exp = Experiment(name=e["name"], kind=e["kind"], description=e["description"],
                     reference=e["reference"], notes=e.get("notes", ""), path=src.path,
                     fixed=spec.fixed, blocks=spec.blocks, tiny=spec.tiny, report=spec.report, paper=spec.paper,
                     source=src, run_settings=spec.run_settings, tiny_settings=spec.tiny_settings)
    # Expand both the full and the tiny grid now, so a bad combination fails at load time.
    for tiny_mode in (False, True):
        for p in exp.points(tiny=tiny_mode):
            check_point(src, p)
    return exp


def default_results_path(exp: Experiment, tiny: bool = False) -> Path:
    d = REPORTS_DIR / exp.name
    return (d / "tiny" if tiny else d) / "results.csv"
