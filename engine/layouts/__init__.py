"""Kernel layouts; importing this package registers every one of them."""
from . import multipass, split, uber, wavefront  # noqa: F401  (each registers itself)
from .common import RAY_TYPES, FrameResult  # noqa: F401
from .registry import LAYOUTS, Layout, get_layout, names, parse_pair, strategy_layout  # noqa: F401


def valid_pairs() -> list[tuple[str, str]]:
    """Every (algorithm, layout) pair that runs."""
    from ..traversal import STRATEGIES
    return [(a, lay) for a in sorted(STRATEGIES) for lay in names() if lay in STRATEGIES[a].layouts]
