"""The experiment file (experiments/<name>.toml) as pydantic models: its tables and each kind's
parameters, with every error one line ``FILE:LINE: [table] key: problem``.

The models say what a value may be: the [experiment] table (:class:`ExperimentTable`), a
[[grid]] block (:class:`GridBlock`: its kind and its axes, each a non-empty list), the run
settings of [fixed] / [tiny] (:class:`RunSettings`), [report] (:class:`ReportTable`), [paper]
(:class:`PaperTable`) and, per kind, the parameters of one measure (:data:`KIND_MODELS`: types,
required keys, allowed values, minimums; strategy, layout, kd-tree and estimator names and
their parameters checked against the engine's registries when a whole grid point is validated).
Pydantic locates a bad value inside its table; :func:`key_line` finds the line where the TOML
gives it. What goes in which table (a list only in [[grid]], a [fixed] key some kind must take,
a [tiny] list only for a grid axis) is the file format's rule, checked by :func:`check_file`.

Values are validated, never converted: the parameters a measure gets (and the point keys that
--resume matches on) are the TOML's own.
"""
import json
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, model_validator
from pydantic_core import PydanticCustomError

from engine.errors import PhotonbenchError
from harness.bench.build import BUILD_STRUCTURES
from harness.bench.frames import RAY_ORDERS

__all__ = ["ConfigError", "Where", "Source", "Block", "Spec", "KIND_MODELS", "KINDS", "RUN_KEYS", "LAYOUTS",
           "RAY_TYPES", "REPORT_STYLES", "KD_TREE_KINDS", "TIMING_ONLY", "ExperimentTable", "GridBlock",
           "RunSettings", "ReportTable", "PaperTable", "PaperResult", "KindParams", "key_line", "show",
           "read_toml", "check_file", "check_point"]


class ConfigError(PhotonbenchError):
    """A malformed experiment file; the message is ``FILE:LINE: [table] key: problem``."""


# -- where a value is in the file ---------------------------------------------------------------
_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\[\]]+?)\s*\]\]?\s*(?:#.*)?$")


def key_line(text: str, table: str, key: str | None = None, index: int = 0) -> int | None:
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


@dataclass
class Where:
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


class Source:
    """An experiment file's path and text: errors name the file and the line."""

    def __init__(self, path: Path, text: str):
        self.path, self.text = path, text

    def display(self) -> str:
        try:
            rel = os.path.relpath(self.path)
        except ValueError:
            return str(self.path)
        return str(self.path) if rel.startswith("..") else rel

    def error(self, where: Where | None, key: str | None, problem: str) -> ConfigError:
        line = key_line(self.text, where.table, key, where.index) if where else None
        loc = f"{self.display()}:{line}" if line else self.display()
        what = f"{where.label()} {key}" if where and key else (where.label() if where else key or "")
        msg = f"{loc}: {what}: {problem}" if what else f"{loc}: {problem}"
        return ConfigError(" ".join(msg.split()))


def show(value) -> str:
    """A value as the file would write it, cut at 60 characters."""
    s = json.dumps(value) if isinstance(value, (str, int, float, bool, list, dict)) else repr(value)
    return s if len(s) <= 60 else s[:57] + "..."


# -- value types ----------------------------------------------------------------------------------
def _fail(problem: str) -> PydanticCustomError:
    """A problem in our words (pydantic keeps it as is; its location says which value)."""
    return PydanticCustomError("photonbench", "{problem}", {"problem": problem})


def _one_of(what: str, choices: tuple) -> AfterValidator:
    def check(v):
        if v not in choices:
            raise _fail(f'"{v}": {what} unknown (known: {", ".join(choices)})')
        return v
    return AfterValidator(check)


def _scalar(v):
    if isinstance(v, (str, int, float, bool)):
        return v
    raise PydanticCustomError("scalar_type", "expected a scalar")


Scalar = Annotated[Any, AfterValidator(_scalar)]
ScalarTable = dict[str, Scalar]   # strategy_params = {depth = 4}, ...

LAYOUTS = ("uber", "split", "multipass")  # checked against engine.layouts when it imports
RAY_TYPES = ("primary", "primary+shadow", "closest", "any")  # closest / any: traversal only (harness.bench.rays)
REPORT_STYLES = ("table", "stages", "scaling", "photons", "kernels", "build")

Device = Annotated[str, Field(description="cpu, cuda:0, ... or best")]
Repeats = Annotated[int, Field(ge=1, description="timed repetitions (median reported)")]
Warmup = Annotated[int, Field(ge=0, description="untimed launches first (compilation, caches)")]
SceneName = Annotated[str, Field(description="built-in scene name, chairs-N, or a .xml/.py file")]
Pixels = Annotated[int, Field(ge=1)]
RayType = Annotated[str, _one_of("ray_type", RAY_TYPES)]
RayOrder = Annotated[str, _one_of("ray_order", RAY_ORDERS),
                     Field(description="closest / any rays: row-major, 8x4 pixel tiles or Morton (Z) order")]
KdTable = Annotated[ScalarTable, Field(description="kd-tree build parameters (engine.accel.kdtree.KdParams)")]


class _Table(BaseModel):
    """A TOML table: values of exactly these types (true/false is no integer; a number may be
    written as an integer), no other keys."""
    model_config = ConfigDict(strict=True, extra="forbid")
    unknown_key: ClassVar[str] = "unknown key (known: {known})"
    expected: ClassVar[dict[str, str]] = {}   # a key's type in words, where the types' own would mislead

    @classmethod
    def unknown(cls, **fmt) -> str:
        return cls.unknown_key.format(known=", ".join(cls.model_fields), **fmt)


# -- the tables -----------------------------------------------------------------------------------
def _report_name(v: str) -> str:
    if not re.fullmatch(r"[a-z0-9][a-z0-9_-]*", v):
        raise _fail(f"must match [a-z0-9][a-z0-9_-]* (it names reports/<name>/), got {show(v)}")
    return v


def _known_kind(v: str) -> str:
    if v not in KIND_MODELS:
        raise _fail(f'"{v}": kind unknown (known: {", ".join(KIND_MODELS)})')
    return v


class ExperimentTable(_Table):
    """[experiment]: what the experiment is and where in the paper."""
    name: Annotated[str, AfterValidator(_report_name), Field(description="names reports/<name>/")]
    kind: Annotated[str, AfterValidator(_known_kind), Field(description="the measure of every block without its own")]
    description: str
    reference: Annotated[str, Field(description="where in the paper")]
    notes: str = ""


class GridBlock(BaseModel):
    """One [[grid]] block: its kind (default: the experiment's) and its axes, each a non-empty
    list; the block's points are the cartesian product of its axes."""
    model_config = ConfigDict(strict=True, extra="allow")
    expected: ClassVar[dict[str, str]] = {"kind": "a string (one kind per block)"}
    expected_extra: ClassVar[str] = "a list of values (the grid's axis)"
    empty_list: ClassVar[str] = "empty list (a grid axis needs at least one value)"
    kind: Annotated[str, AfterValidator(_known_kind)] | None = None
    __pydantic_extra__: dict[str, Annotated[list, Field(min_length=1)]]


class RunSettings(_Table):
    """Settings of the run itself, in [fixed] (or [tiny]) beside the parameters; not passed to measures."""
    trials: Annotated[int, Field(ge=1, description="independent measurements of every point, interleaved")] | None = None


class ReportImage(_Table):
    """[[report.images]]: an image beside the README, with its caption."""
    file: str
    caption: Any = None


class ReportTable(_Table):
    """[report], read by harness.report."""
    style: Annotated[str, _one_of("report style", REPORT_STYLES)] | None = None
    metric: str | None = None
    columns: str | None = None
    baseline: ScalarTable | None = None
    title: str | None = None
    images: list[ReportImage] | None = None


class PaperResult(BaseModel):
    """[[paper.results]]: one of the paper's numbers. Keys that are parameters select the rows it
    compares with; other keys are metrics (fps, seconds, traversal_pct, ...)."""
    model_config = ConfigDict(strict=True, extra="allow")
    work: str
    label: str | None = None
    structure: str | None = None
    note: str | None = None
    device: str | None = None
    __pydantic_extra__: dict[str, Scalar]


class PaperTable(_Table):
    """[paper]: the paper's device and numbers, read by harness.report."""
    unknown_key: ClassVar[str] = "unknown key (known: {known}; numbers go in [[paper.results]])"
    device: str | None = None
    source: str | None = None
    notes: str | None = None
    results: list[PaperResult] | None = None


# -- the parameters of each kind ------------------------------------------------------------------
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


def _point_error(key: str, problem: str) -> PydanticCustomError:
    """An error of a whole point, reported at `key` (the line where the point's `key` is set)."""
    return PydanticCustomError("point", "{problem}", {"problem": problem, "key": key})


class KindParams(_Table):
    """The parameters of one measure (``harness.bench.measures.MEASURES[KIND](**params)``).
    Validated a value at a time while the file is read, then once per grid point with
    ``context={"point": True}``: required keys, and names against the engine's registries."""
    KIND: ClassVar[str] = ""
    unknown_key: ClassVar[str] = "unknown parameter for kind {kind} (known: {known})"

    @classmethod
    def unknown(cls, **fmt) -> str:
        return super().unknown(kind=cls.KIND, **fmt)

    @model_validator(mode="wrap")
    @classmethod
    def _names_known(cls, data, handler, info: ValidationInfo):
        params = handler(data)   # types and required keys first
        if info.context and info.context.get("point"):
            _check_names(cls.KIND, data)
        return params


def _check_names(kind: str, p: dict):
    """A point's scene, layout, strategy, kd-tree and estimator against the engine's registries."""
    scene = p.get("scene")
    if isinstance(scene, str) and not re.search(r"\.(xml|py)$", scene) and "/" not in scene:
        try:
            from engine.scene import builtin as scenes
            known = scenes.names()
            if scene not in known and not scenes.parametric(scene):
                raise _point_error("scene", f'"{scene}": scene unknown (known: {", ".join(known)}, chairs-N, '
                                            "or a .xml/.py file)")
        except ImportError:
            pass
    reg = _registries()
    strategies, kd_params, layouts = reg if reg is not None else (None, None, None)
    layout = p.get("layout")
    if layout is not None:
        known = sorted(layouts) if layouts else list(LAYOUTS)
        if layout not in known:
            raise _point_error("layout", f'"{layout}": layout unknown (known: {", ".join(known)})')
        if layouts and "layout_params" in p:
            try:
                layouts[layout].Params.from_params(dict(p["layout_params"]))
            except (TypeError, ValueError) as e:
                raise _point_error("layout_params", f"layout {layout}: {e}") from None
    if reg is None:
        return
    name = p.get("strategy")
    if name is not None:
        if name not in strategies:
            raise _point_error("strategy", f'"{name}": strategy unknown (known: {", ".join(sorted(strategies))})')
        cls = strategies[name]
        if layout is not None and layout not in cls.layouts:
            raise _point_error("layout", f"strategy {name} runs only in layout(s) {', '.join(cls.layouts)}, not "
                                         f"{layout} (put it in its own [[grid]] block)")
        try:
            cls.Params.from_params(dict(p.get("strategy_params") or {}))
        except (TypeError, ValueError) as e:
            key = "strategy_params" if "strategy_params" in p else "strategy"
            raise _point_error(key, f"strategy {name}: {e}") from None
    elif "strategy_params" in p:
        raise _point_error("strategy_params", "given without a strategy")
    if "kd_params" in p:
        try:
            kd_params.from_params(dict(p["kd_params"]))
        except (TypeError, ValueError) as e:
            raise _point_error("kd_params", str(e)) from None
        if kind == "build" and "builder" in p["kd_params"]:
            raise _point_error("kd_params", "kind build: give the kd-tree builder as the builder axis (kd-cpu, kd-gpu)")
    _check_estimator(p)
    if "leaf_parts" in p and p["leaf_parts"] != 1 and p.get("layout") != "split":
        raise _point_error("leaf_parts", f"leaf_parts = {p['leaf_parts']} needs layout split (got {p.get('layout')})")


def _check_estimator(p: dict):
    """estimator / estimator_params of a photons point against the estimator registry."""
    name = p.get("estimator")
    if name is None:
        if "estimator_params" in p:
            raise _point_error("estimator_params", "given without an estimator")
        return
    try:
        from engine.photon.estimators import ESTIMATORS, estimator_params
    except Exception:  # an engine module mid-edit must not stop configs from loading
        return
    if name not in ESTIMATORS:
        raise _point_error("estimator", f'"{name}": estimator unknown (known: {", ".join(sorted(ESTIMATORS))})')
    try:
        estimator_params(name, dict(p.get("estimator_params") or {}))
    except (TypeError, ValueError) as e:
        raise _point_error("estimator_params" if "estimator_params" in p else "estimator", str(e)) from None


class RaysParams(KindParams):
    """harness.bench.rays.measure_rays: one (strategy, layout) on one frame's rays."""
    KIND: ClassVar[str] = "rays"
    scene: SceneName
    width: Pixels
    height: Pixels
    strategy: Annotated[str, Field(description="traversal algorithm (engine.traversal registry)")]
    layout: Annotated[str, Field(description="kernel layout (engine.layouts registry)")]
    ray_type: RayType
    strategy_params: ScalarTable | None = Field(None, description="the strategy's parameters, e.g. {depth = 4}")
    layout_params: ScalarTable | None = Field(None, description="the layout's parameters")
    kd_params: KdTable | None = None
    leaf_parts: Pixels | None = Field(None, description="split layout: cut the leaf list into n parts")
    ray_order: RayOrder | None = None
    device: Device | None = None
    repeats: Repeats | None = None
    warmup: Warmup | None = None


class MitsubaRaysParams(KindParams):
    """harness.bench.mitsuba.measure_mitsuba_rays: the Mitsuba peer on the same rays."""
    KIND: ClassVar[str] = "mitsuba-rays"
    scene: SceneName
    width: Pixels
    height: Pixels
    ray_type: RayType
    ray_order: RayOrder | None = None
    device: Device | None = None
    repeats: Repeats | None = None
    warmup: Warmup | None = None


class PhotonsParams(KindParams):
    """harness.bench.photons.measure_photons: a whole photon-mapped frame."""
    KIND: ClassVar[str] = "photons"
    scene: SceneName
    width: Pixels
    height: Pixels
    photons: Pixels = Field(description="photons per pass")
    passes: Pixels
    strategy: str | None = None
    layout: str | None = None
    photon_index: str | None = Field(None, description="spatial index of the photon map")
    photon_groups: str | int | bool | None = Field(
        None, description="coherent (groups of 32 share a direction) or independent")
    seed: Annotated[int, Field(ge=0)] | None = None
    cell_factor: Annotated[float, Field(ge=0.25)] | None = Field(None, description="photon-index cell edge / gather radius")
    cut_factor: Annotated[float, Field(ge=0.0)] | None = Field(
        None, description="kd-cells: merge subtrees within this many cells (0: tree leaves)")
    estimator: str | None = Field(None, description="radiance estimator (engine.photon.estimators): direct-vis "
                                                    "(default), nee, final-gather, sppm")
    estimator_params: ScalarTable | None = Field(None, description="the estimator's parameters, e.g. {gather_rays = 16}")
    image: bool | None = Field(None, description="true: keep the frame as EXR + PNG in images/ beside the results "
                                                 "(the report shows it)")
    kd_params: KdTable | None = None
    device: Device | None = None
    repeats: Repeats | None = None
    warmup: Warmup | None = None


class KernelsParams(KindParams):
    """harness.bench.kernels.measure_kernels: every kernel of a (strategy, layout) frame."""
    KIND: ClassVar[str] = "kernels"
    strategy: str
    layout: str
    scene: str | None = Field(None, description="scene the kernels are compiled for (the measure's default: cornell-box)")
    ray_type: RayType | None = None
    kd_params: KdTable | None = None
    device: Device | None = None


class BuildParams(KindParams):
    """harness.bench.build.measure_build: the build time of one acceleration structure."""
    KIND: ClassVar[str] = "build"
    scene: SceneName
    builder: Annotated[str, _one_of("builder", BUILD_STRUCTURES),
                       Field(description="kd-cpu / kd-gpu (engine.accel KD_BUILDERS), Warp's wp.Mesh BVH "
                                         "constructors or mitsuba (its scene construction)")]
    kd_params: ScalarTable | None = Field(None, description="kd-tree build parameters (KdParams, without builder: "
                                                            "that is the builder axis)")
    compare_cpu: bool | None = Field(None, description="kd-gpu: also build the cpu builder's tree and compare SAH "
                                                       "costs (default true; false validates by structure alone, for "
                                                       "scenes where the numpy build takes minutes)")
    device: Device | None = None
    repeats: Repeats | None = None
    warmup: Warmup | None = None


KIND_MODELS: dict[str, type[KindParams]] = {m.KIND: m for m in (RaysParams, MitsubaRaysParams, PhotonsParams,
                                                                 KernelsParams, BuildParams)}
# kind -> its parameters (name -> pydantic FieldInfo: annotation, is_required(), description)
KINDS = {kind: m.model_fields for kind, m in KIND_MODELS.items()}
RUN_KEYS = RunSettings.model_fields
# Kinds that trace through a kd-tree: `bench --kd-builder` sets kd_params.builder on their points.
KD_TREE_KINDS = ("rays", "photons", "kernels")
# Parameters that change how precisely a point is timed, not what is measured: not part of
# the key that --resume matches on.
TIMING_ONLY = ("repeats", "warmup")


# -- pydantic's errors in our words ----------------------------------------------------------------
_TYPE_NAMES = {"string_type": "a string", "int_type": "an integer", "float_type": "a number",
               "bool_type": "true or false", "dict_type": "a table", "list_type": "a list", "model_type": "a table"}
_UNION_MEMBERS = ("str", "int", "float", "bool")   # pydantic's name of each type tried in a union


def _errors(model: type[BaseModel], data, context: dict | None = None) -> list[dict]:
    try:
        model.model_validate(data, context=context)
    except ValidationError as e:
        return e.errors(include_url=False)
    return []


def _explain(errors: list[dict], model: type[BaseModel]) -> list[tuple[tuple, str, str]]:
    """(location, pydantic's error type, problem in our words) of each bad value; the members of a
    union that a value fails are one problem ("expected a string or an integer")."""
    merged: dict[tuple, dict] = {}
    for e in errors:
        loc = tuple(e["loc"])
        if e["type"] in _TYPE_NAMES and len(loc) > 1 and loc[-1] in _UNION_MEMBERS:
            loc = loc[:-1]
        m = merged.setdefault(loc, {**e, "types": []})
        if e["type"] in _TYPE_NAMES:
            m["types"].append(_TYPE_NAMES[e["type"]])
    out = []
    for loc, e in merged.items():
        key, sub, got, typ = (loc[0] if loc else None), loc[1:], show(e.get("input")), e["type"]
        if typ in _TYPE_NAMES:
            names = getattr(model, "expected", {}).get(key) or (
                getattr(model, "expected_extra", None) if key not in model.model_fields else None)
            problem = f"expected {names or ' or '.join(e['types'])}, got {got}"
        elif typ == "scalar_type":
            problem = f"{sub[0]}: expected a scalar, got {got}" if sub else f"expected a scalar, got {got}"
        elif typ == "greater_than_equal":
            problem = f"must be >= {e['ctx']['ge']:g}, got {got}"
        elif typ == "too_short":
            problem = getattr(model, "empty_list", "empty list")
        elif typ == "missing":
            problem = f"missing required key '{key}'"
        elif typ == "extra_forbidden":
            problem = model.unknown()
        else:  # ours (photonbench, point), or pydantic's own words for anything else
            problem = e["msg"]
        out.append((loc, typ, problem))
    return out


def _first(src: Source, where: Where, model: type[BaseModel], errors: list[dict]) -> ConfigError:
    """The first problem in the file (a missing key, at the table's header, after the others)."""
    found = []
    for loc, typ, problem in _explain(errors, model):
        key = None if typ == "missing" or not loc else loc[0]
        line = key_line(src.text, where.table, key, where.index) or 0
        found.append((typ == "missing", line, len(found), src.error(where, key, problem)))
    return min(found)[-1]


def _check_table(src: Source, where: Where, model: type[BaseModel], data, context=None):
    errors = _errors(model, data, context)
    if errors:
        raise _first(src, where, model, errors)


# -- reading the file ----------------------------------------------------------------------------
def read_toml(path: Path) -> tuple[dict, Source]:
    """The file's tables and its text; a syntax error is one line naming the line."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise PhotonbenchError(f"cannot read experiment {path}: {e}") from None
    src = Source(path, text)
    try:
        return tomllib.loads(text), src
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


@dataclass
class Block:
    """One [[grid]] block, checked: its kind, its axes (key -> values) and where it is."""
    kind: str
    axes: dict[str, list]
    where: Where


@dataclass
class Spec:
    """What an experiment file says, every table checked (harness.bench.experiment builds the
    Experiment from it)."""
    experiment: dict
    fixed: dict
    blocks: list[Block]
    tiny: dict
    report: dict
    paper: dict
    run_settings: dict   # RUN_KEYS from [fixed]
    tiny_settings: dict  # RUN_KEYS from [tiny]


_TOP = ("experiment", "fixed", "grid", "tiny", "report", "paper")


def check_file(data: dict, src: Source) -> Spec:
    """Every table of the file; the first problem found raises ConfigError."""
    top = Where("")
    for k in data:
        if k not in _TOP:
            table_form = key_line(src.text, "", k) is None  # [k] or [[k]], not a top-level key
            raise src.error(Where(k, 0, False) if table_form else top, None if table_form else k,
                            f"unknown {'table' if table_form else 'key'} (known tables: {', '.join(sorted(_TOP))})")
    for k in ("experiment", "fixed", "tiny", "report", "paper"):
        if k in data and not isinstance(data[k], dict):
            raise src.error(top, k, f"must be a table [{k}], got {show(data[k])}")
    if "experiment" not in data:
        raise src.error(None, None, "missing required table [experiment] (name, kind, description, reference)")
    _check_table(src, Where("experiment"), ExperimentTable, data["experiment"])
    e = data["experiment"]
    blocks = _check_grid(src, data.get("grid", {}), e["kind"])
    kinds = list(dict.fromkeys(b.kind for b in blocks))
    fixed, run_settings = _check_settings(src, Where("fixed"), dict(data.get("fixed", {})), kinds, blocks, {})
    tiny, tiny_settings = _check_settings(src, Where("tiny"), dict(data.get("tiny", {})), kinds, blocks, fixed)
    report = data.get("report", {})
    _check_report(src, report)
    paper = data.get("paper", {})
    _check_paper(src, paper)
    return Spec(experiment=e, fixed=fixed, blocks=blocks, tiny=tiny, report=report, paper=paper,
                run_settings=run_settings, tiny_settings=tiny_settings)


def _check_grid(src: Source, raw, default_kind: str) -> list[Block]:
    if isinstance(raw, dict):
        raw_blocks, array = [raw], False
    elif isinstance(raw, list) and all(isinstance(b, dict) for b in raw):
        raw_blocks, array = raw, True
    else:
        raise src.error(Where(""), "grid", "must be a table [grid] or tables [[grid]]")
    blocks = []
    for i, rb in enumerate(raw_blocks or [{}]):
        bw = Where("grid", i, array)
        shape = {loc[0]: problem for loc, _, problem in _explain(_errors(GridBlock, rb), GridBlock)}
        if "kind" in shape:
            raise src.error(bw, "kind", shape["kind"])
        kind = rb.get("kind", default_kind)
        model = KIND_MODELS[kind]
        for k, v in rb.items():   # in file order: the first bad key is the one reported
            if k == "kind":
                continue
            if k in RUN_KEYS:
                raise src.error(bw, k, f"{k} is a setting of the whole run, not a grid axis: put it in [fixed]")
            if k not in model.model_fields:
                raise src.error(bw, k, model.unknown())
            if k in shape:
                raise src.error(bw, k, shape[k])
            for item in v:
                _check_values(src, bw, model, {k: item})
        blocks.append(Block(kind, {k: v for k, v in rb.items() if k != "kind"}, bw))
    return blocks


def _check_values(src: Source, where: Where, model: type[KindParams], values: dict):
    """Values of some of a kind's parameters (the others are given elsewhere: not missing)."""
    errors = [e for e in _errors(model, values) if e["type"] != "missing"]
    if errors:
        raise _first(src, where, model, errors)


def _check_settings(src: Source, where: Where, table: dict, kinds: list[str], blocks: list[Block],
                    fixed: dict) -> tuple[dict, dict]:
    """[fixed] or [tiny] (``fixed``: the [fixed] parameters, for [tiny]) -> (parameters, run settings).
    A key must be a parameter of some kind of the experiment, and is checked against each that
    takes it. [fixed] holds one value per key; a [tiny] list replaces a grid axis."""
    settings = {}
    for k in [k for k in table if k in RUN_KEYS]:
        v = table.pop(k)
        if isinstance(v, list):
            raise src.error(where, k, "expected an integer (one value for the whole run), got a list")
        _check_table(src, where, RunSettings, {k: v})
        settings[k] = v
    models = [KIND_MODELS[kd] for kd in kinds]
    known_any = {k for m in models for k in m.model_fields}
    tiny = where.table == "tiny"
    for k, v in table.items():
        if k not in known_any:
            raise src.error(where, k, f"unknown parameter for kind(s) {', '.join(kinds)} "
                                      f"(known: {', '.join(sorted(known_any))})")
        if isinstance(v, list) and not tiny:
            raise src.error(where, k, "a list in [fixed] (lists that vary go in [grid])")
        if isinstance(v, list):
            if not v:
                raise src.error(where, k, "empty list")
            if not any(k in b.axes for b in blocks):
                raise src.error(where, k, "a list, but this key is not a grid axis (give one value)")
            if k in fixed:
                raise src.error(where, k, "a list, but this key is set in [fixed] (give one value)")
        for item in (v if isinstance(v, list) else [v]):
            for m in models:
                if k in m.model_fields:
                    _check_values(src, where, m, {k: item})
    return table, settings


def _check_report(src: Source, report: dict):
    rw = Where("report")
    errors = _errors(ReportTable, report)
    images = [e for e in errors if tuple(e["loc"])[:1] == ("images",) and len(e["loc"]) > 1]
    if images:  # [[report.images]]: file (beside the README), caption
        i = images[0]["loc"][1]
        raise src.error(Where("report.images", i, True), "file",
                        f"expected a table with file (a path) and caption, got {show(report['images'][i])}")
    if errors:
        raise _first(src, rw, ReportTable, errors)


def _check_paper(src: Source, paper: dict):
    pw = Where("paper")
    errors = _errors(PaperTable, paper)
    results = [e for e in errors if tuple(e["loc"])[:1] == ("results",) and len(e["loc"]) > 1]
    if not results:
        if errors:
            raise _first(src, pw, PaperTable, errors)
        return
    i = results[0]["loc"][1]
    if not isinstance(paper["results"][i], dict):
        raise src.error(pw, "results", "must be tables [[paper.results]]")
    prw = Where("paper.results", i, True)
    mine = [{**e, "loc": tuple(e["loc"])[2:]} for e in results if e["loc"][1] == i]
    if any(e["loc"][:1] == ("work",) for e in mine):
        raise src.error(prw, "work" if "work" in paper["results"][i] else None,
                        "missing or non-string 'work' (e.g. \"this paper\" or \"[2]\")")
    raise _first(src, prw, PaperResult, mine)


def check_point(src: Source, p):
    """A whole grid point (``p.kind``, ``p.params``, where each was set in ``p.origin``, its
    block ``p.block``): its required parameters, then names against the engine's registries."""
    model = KIND_MODELS[p.kind]
    errors = _errors(model, p.params, context={"point": True})
    if not errors:
        return
    missing = [e["loc"][0] for e in errors if e["type"] == "missing"]
    if missing:
        raise src.error(p.block, None, f"kind {p.kind}: missing required parameter '{missing[0]}' "
                                       "(set it in [fixed] or as a grid list)")
    e = errors[0]
    if e["type"] == "point":
        raise src.error(p.origin.get(e["ctx"]["key"]), e["ctx"]["key"], e["msg"])
    (loc, _, problem), = _explain([e], model)
    raise src.error(p.origin.get(loc[0]) if loc else p.block, loc[0] if loc else None, problem)
