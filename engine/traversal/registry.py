"""Registry of traversal algorithms, keyed by the name used on the CLI and in experiments."""
from __future__ import annotations

import functools

from ..errors import unknown

STRATEGIES: dict[str, type] = {}


class TraversalStrategy:
    """A traversal algorithm over the kd-tree.

    Subclasses set `name` and `Params` (a frozen dataclass with `from_params(dict)` that owns
    the defaults and rejects unknown keys), and build the device walk function with
    `make_walk(handle, stats, fetch_node, kind)`: `walk(accel, side, ray, o, d, t_min, t_max) ->
    (t, prim)`, calling the leaf handler (engine/traversal/leaf.py) at each leaf, front to back,
    and reading nodes with `fetch_node` (engine/traversal/common.py: scalar or vector loads);
    `kind` names the handler ("closest", "any", "record") for walks that treat one differently.
    """
    name = ""
    Params = None
    uses_kdtree = True
    vector_loads_default = True  # the uber layout's vector loads when its params leave them unset
    layouts = ("uber", "split", "multipass", "wavefront")  # kernel layouts it can run in

    @property
    def exact_any_hit(self) -> bool:
        """Whether its any-hit walk traces the ray as given (ropes' light_leaf walks it backwards,
        so those rows are validated by the peers' rule)."""
        return True

    def prepare(self, scene, accel, device):
        """Hook for strategies with their own device data (warp-bvh builds its wp.Mesh)."""
        return accel

    def prepare_tree(self, tree, accel, device, scene=None):
        """Hook for strategies with their own per-tree device data (ropes: the leaves' ropes and
        boxes, and the camera's leaf from `scene`); called after upload_kdtree, before prepare. A
        separate hook, not a `tree` argument of prepare, so existing overrides of prepare keep
        their signature."""
        return accel

    def __init__(self, params=None):
        self.params = params if params is not None else self.Params.from_params({})

    def make_walk(self, handle, stats: bool, fetch_node, kind: str = ""):
        raise NotImplementedError

    @functools.cache
    def walk(self, handler: str, stats: bool, vector_loads: bool = False, triangles: str = "inline",
             leaf_refs: str = "array", intersection: str = "watertight", cutouts: bool = False):
        """The walk for a leaf handler; `vector_loads` reads nodes and triangles with 64- and
        128-bit loads, `triangles` = "indexed" reads a leaf's triangles through their indices
        (128-bit loads) instead of from per-reference copies, `leaf_refs` = "node" takes a
        leaf's reference range from its node instead of leaf_begin, `intersection` = "woop"
        tests Woop's precomputed unit-triangle records instead of the vertices (kd-tree walks
        only: other accelerators ignore all four). `cutouts`: closest and any-hit rays pass
        through the scene's alpha cut-outs (engine/traversal/cutout.py: the closest walk, continued)."""
        from .common import NODE_FETCH
        from .leaf import leaf_handlers
        if cutouts:
            if handler == "record":
                raise ValueError("leaf lists (the split layout's record walk) cannot pass through cut-outs")
            from .cutout import cutout_walk
            return cutout_walk(self.walk("closest", stats, vector_loads, triangles, leaf_refs, intersection))
        if not self.uses_kdtree:
            vector_loads, triangles, leaf_refs, intersection = False, "inline", "array", "watertight"
        return self.make_walk(leaf_handlers(triangles, vector_loads, leaf_refs == "node", intersection)[handler],
                              stats, NODE_FETCH[vector_loads], handler)

    def __hash__(self):
        return hash((self.name, self.params))

    def __eq__(self, other):
        return isinstance(other, TraversalStrategy) and (self.name, self.params) == (other.name, other.params)


def register(cls):
    STRATEGIES[cls.name] = cls
    return cls


def get_strategy(name: str, params: dict | None = None) -> TraversalStrategy:
    if name not in STRATEGIES:
        raise unknown("strategy", name, STRATEGIES)
    cls = STRATEGIES[name]
    try:
        p = cls.Params.from_params(dict(params or {}))
    except (TypeError, ValueError) as e:
        from ..errors import PhotonbenchError
        raise PhotonbenchError(f"strategy {name}: {e}") from None
    return cls(p)


def names() -> list[str]:
    return sorted(STRATEGIES)
