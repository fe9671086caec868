"""Like for like: the best kd-tree configuration of our engine against the peers, Warp's BVH (SAH
builder) and Mitsuba 3, on the same rays of the same run.

"Our best" / "best kd-tree" is never a peer. Mitsuba's rays are compared only on the
traversal-only ray types (closest, any), never with our frames (which shade). A rays row's
``median_ms`` (and the fps / mrays_per_s made from it, which every ratio uses) is the kernels'
GPU time for us and the peers alike.
"""
from __future__ import annotations

import math

from harness.report.quantities import HIGHER_IS_BETTER, as_float, is_missing, is_valid, q_of, ratio, same_value
from harness.report.rows import commit_of, params_of


PEER_STRATEGIES = ("warp-bvh",)     # strategies of the engine that run a peer's structure (Warp's BVH)
PEER_KINDS = ("mitsuba-rays",)
TRAVERSAL_RAY_TYPES = ("closest", "any")   # traversal only: the work Mitsuba's rays do too (no shading)
# Targets set by the project's issues (the CSVs cannot hold them).
KD_VS_BVH_TARGET = 1.5          # issue 12: best kd-tree strategy >= 1.5x warp-bvh (SAH), same run
KD_VS_MITSUBA_TARGET = 1.2      # issue 12: and >= 1.2x Mitsuba's OptiX on the same rays


def is_ours(r) -> bool:
    """A row of our own kd-tree engine: never a peer (Warp's BVH, Mitsuba), so "our best" and
    "best kd-tree" are always ours."""
    return r.get("kind") not in PEER_KINDS and str(r.get("strategy")) not in PEER_STRATEGIES


def _same_work(a, b) -> bool:
    """Two rows of rays that traced the same rays: scene, resolution, ray type and ray order."""
    return all(same_value(a.get(c), b.get(c)) for c in ("scene", "resolution", "ray_type")) and _order(a) == _order(b)


def _order(r) -> str:
    o = r.get("ray_order")
    return "tiles" if is_missing(o) or o == "" else str(o)


def kd_vs_peers(ok: list[dict], metric: str = "fps", pivot: str | None = "ray_type", pvals=None,
                other_peers: list[dict] | None = None):
    """[(pivot value, best validated kd-tree row, best Warp BVH (SAH) row or None, Mitsuba row or
    None, Ratio vs the BVH or None, Ratio vs Mitsuba or None)] for each pivot value with a
    validated kd-tree row and at least one peer (a Ratio says if the peer failed validation).
    Mitsuba is compared on the traversal-only ray types alone (identical work there; its
    primary(+shadow) rows time intersection alone, our frames shade too), and every peer only
    with the best kd-tree row's scene, resolution and ray type, whatever the pivot.
    ``other_peers``: Mitsuba rows of other experiments (same rays, same commit): where one of
    them is faster, it is the peer (the conservative choice; its ``_experiment`` says where).
    Ratios are ours over theirs (above 1: the kd-tree is faster) for rates and times alike."""
    higher = metric in HIGHER_IS_BETTER
    def default_order(r):  # peers and kd-tree on the same ray order (the experiment's default)
        return _order(r) == "tiles"
    ours = [r for r in ok if r.get("kind") == "rays" and default_order(r)]
    kd = [r for r in ours if is_ours(r) and is_valid(r) and not math.isnan(as_float(r.get(metric)))]
    bvh = [r for r in ours if r.get("strategy") == "warp-bvh" and params_of(r).get("builder", "sah") == "sah"]
    def traversal_only(r):
        return r.get("kind") == "mitsuba-rays" and default_order(r) and str(r.get("ray_type")) in TRAVERSAL_RAY_TYPES
    mit = [r for r in ok if traversal_only(r)]
    commits = {commit_of(r) for r in kd}
    mit += [r for r in (other_peers or []) if traversal_only(r) and is_valid(r) and commit_of(r) in commits]
    if pvals is None:
        pvals = list(dict.fromkeys(r.get(pivot) for r in ours)) if pivot else [None]

    def vs(best, peer, name):
        if peer is None:
            return None
        return ratio(q_of(best, metric, "kd-tree"), q_of(peer, metric, name)) if higher else \
            ratio(q_of(peer, metric, name), q_of(best, metric, "kd-tree"))
    out = []
    for pv in pvals:
        k = [r for r in kd if pivot is None or same_value(r.get(pivot), pv)]
        b = [r for r in bvh if pivot is None or same_value(r.get(pivot), pv)]
        m = [r for r in mit if pivot is None or same_value(r.get(pivot), pv)]
        if not k:
            continue
        best = (max if higher else min)(k, key=lambda r: as_float(r.get(metric)))
        b = [r for r in b if _same_work(r, best)]
        m = [r for r in m if _same_work(r, best)]
        if not (b or m):
            continue
        # each in its own best layout: the fastest validated BVH row (uber, wavefront, ...)
        good = [r for r in b if is_valid(r) and not math.isnan(as_float(r.get(metric)))]
        b0 = (max if higher else min)(good, key=lambda r: as_float(r.get(metric))) if good else (b[0] if b else None)
        m0 = (max if higher else min)(m, key=lambda r: as_float(r.get(metric))) if m else None
        out.append((pv, best, b0, m0, vs(best, b0, "warp-bvh"), vs(best, m0, "Mitsuba")))
    return out
