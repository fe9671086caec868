"""Registry of kernel layouts (orthogonal to the traversal algorithm)."""
from __future__ import annotations

from ..errors import PhotonbenchError, unknown

LAYOUTS: dict[str, type] = {}


class Layout:
    """How traversal, intersection and shading are cut into kernels.

    `trace(tracer, o, d, t_max, kind, timer)` traces device ray arrays ('closest' or 'any')
    and returns device arrays (t, prim); `frame(tracer, ray_type, timer)` runs the
    benchmark frame (engine/layouts/common.py) and returns a FrameResult.
    """
    name = ""
    Params = None

    @property
    def watertight(self) -> bool:
        """Whether its kd-tree walks use the watertight test, so that they must agree with the
        reference strategy exactly (else they are validated like the peers)."""
        return getattr(self.params, "intersection", "watertight") == "watertight"

    def __init__(self, params=None):
        self.params = params if params is not None else self.Params.from_params({})

    def trace_kernels(self, tracer, kind: str, stats: bool = False) -> list:
        """The kernels `trace` launches for rays of `kind` (closest / any), for their registers
        and occupancy: by default the frame's kernels without shadows (a layout whose trace
        kernels differ says so)."""
        return self.kernels(tracer, "primary", stats)

    @property
    def block_dim(self) -> int:
        return getattr(self.params, "block_dim", 256)


def register(cls):
    LAYOUTS[cls.name] = cls
    return cls


def get_layout(name: str, params: dict | None = None) -> Layout:
    if name not in LAYOUTS:
        raise unknown("layout", name, LAYOUTS)
    cls = LAYOUTS[name]
    try:
        return cls(cls.Params.from_params(dict(params or {})))
    except (TypeError, ValueError) as e:
        raise PhotonbenchError(f"layout {name}: {e}") from None


def strategy_layout(strategy, name: str, what: str = "photon mapping") -> Layout:
    """Layout `name` for rays of traversal strategy `strategy` (one-line error where the
    strategy does not run in it)."""
    if name not in strategy.layouts:
        raise PhotonbenchError(f"{what}: strategy {strategy.name} does not run in the {name} layout "
                               f"(it runs in: {', '.join(strategy.layouts)})")
    return get_layout(name)


def names() -> list[str]:
    return sorted(LAYOUTS)


def parse_pair(strategy: str, layout: str | None) -> tuple[str, str]:
    """`--strategy ALGO/LAYOUT` or `--strategy ALGO --layout LAYOUT`."""
    if "/" in strategy:
        algo, lay = strategy.split("/", 1)
        if layout and layout != lay:
            raise PhotonbenchError(f"--strategy {strategy} and --layout {layout} disagree")
        return algo, lay
    return strategy, layout or "uber"
