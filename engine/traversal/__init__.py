"""Traversal algorithms; importing this package registers every one of them."""
from . import kd_restart, local_stack, ropes, short_stack, warp_bvh  # noqa: F401  (each registers itself)
from .registry import STRATEGIES, TraversalStrategy, get_strategy, names  # noqa: F401
