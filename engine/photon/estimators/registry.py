"""Registry of radiance estimators: how a photon map becomes an image, selected by name.

An estimator decides, for every pass of the photon mapper (engine/photon/mapper.py), which
gather points there are and what they see: the eye's visible points (engine/photon/eye.py),
direct light by shadow rays, final-gather points, per-pixel statistics; which photon maps
the index builds (engine/photon/index: class mask and radius each); what each point gathers
after every photon generation; and how the pass becomes an image. All of them share the
photon tracing, the indexes and the gathers.

Subclasses set `name` and `Params` (a frozen dataclass with `from_params(dict)` that owns
the defaults, checks ranges and rejects unknown keys, like engine/traversal's), and override
the hooks below; the defaults are the paper's direct visualisation.
"""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass

from ...errors import PhotonbenchError, check_bool, check_params, unknown
from ..index.base import MapSpec
from ..record import ALL_CLASSES

ESTIMATORS: dict[str, type] = {}


def _coerce(name: str, value, kind):
    """A parameter from a TOML value or a CLI string ("16", "0.5", "true")."""
    if kind is bool:
        return check_bool(name, value)
    try:
        if kind is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError
            return int(value)
        if kind is float:
            if isinstance(value, bool):
                raise ValueError
            return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {'an integer' if kind is int else 'a number'} (got {value!r})") from None
    return value


class EstimatorParams:
    """Base of the estimators' parameter dataclasses: from_params reads every field with its
    default, converts CLI strings, rejects unknown keys, then `check()` tests ranges."""

    @classmethod
    def from_params(cls, d: dict | None):
        d = check_params(cls, d)
        hints = typing.get_type_hints(cls)
        kw = {f.name: _coerce(f.name, d[f.name], hints[f.name]) for f in dataclasses.fields(cls) if f.name in d}
        p = cls(**kw)
        p.check()
        return p

    def check(self):
        pass

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class NoParams(EstimatorParams):
    pass


class Estimator:
    """One device's estimator of a render (its buffers live on the pass runner's device).

    Hooks, called by the pass runner (`runner`: engine/photon/mapper.py's _PassRunner, whose
    `pass_info` is (k, photons of the pass, radius, first radius)):
      setup(runner)           once: device buffers
      eye(runner, seed)       eye rays (and whatever happens at the first diffuse hit)
      maps(radius, base)      the photon maps of the pass (MapSpec list, at most MAX_MAPS)
      gather(runner, radius)  after every photon generation
      resolve(runner)         the pass's image into runner.img
      final_image(runner)     stateful estimators: the image after the last pass
    """
    name = ""
    Params = NoParams
    stateful = False  # per-pixel state carried from pass to pass: one device, passes in order
    bidirectional = False  # light and camera subpaths: its own pass runner (engine/photon/vcm)
    radius_scale = 1.0     # its default radius over the photon maps' (PhotonParams.default_radius)

    def __init__(self, params=None):
        self.params = params if params is not None else self.Params.from_params({})

    @classmethod
    def check(cls, pm, params):
        """Reject combinations with the photon-mapping parameters pm (PhotonParams)."""

    @classmethod
    def pass_radii(cls, pm, r0: float) -> list[float]:
        """The gather radius of every pass: pm's (fixed, or shrinking with --progressive)."""
        return pm.radii(r0)

    def setup(self, runner):
        pass

    def eye(self, runner, seed: int):
        runner.trace_eye(seed)

    def maps(self, radius: float, base: float) -> list[MapSpec]:
        return [MapSpec("global", ALL_CLASSES, radius, base)]

    def gather(self, runner, radius: float):
        runner.index.gather(runner.vp, runner.block, radius, 0)

    def resolve(self, runner):
        runner.resolve_visible_points()

    def final_image(self, runner):
        raise NotImplementedError

    def stats(self) -> dict:
        return {}

    def kernels(self, runner) -> list:
        """Kernels whose modules the runner loads before the first frame (compile time apart)."""
        return []


def register(cls):
    ESTIMATORS[cls.name] = cls
    return cls


def estimator_params(name: str, params: dict | None = None):
    """The Params of estimator `name` from a dict (one-line PhotonbenchError when wrong)."""
    if name not in ESTIMATORS:
        raise unknown("estimator", name, ESTIMATORS)
    try:
        return ESTIMATORS[name].Params.from_params(dict(params or {}))
    except (TypeError, ValueError) as e:
        raise PhotonbenchError(f"estimator {name}: {e}") from None


def get_estimator(name: str, params: dict | None = None) -> Estimator:
    return ESTIMATORS[name](estimator_params(name, params))


def names() -> list[str]:
    return sorted(ESTIMATORS)
