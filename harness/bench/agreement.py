"""Hit agreement with Mitsuba: compare two hit sets, excusing rays through cracks (the tests
and the bench's validation of the Mitsuba peer rows use it).

The Mitsuba Cornell box walls leave ~1 ulp cracks at the corners that Mitsuba's
intersector hits and a watertight test can miss; a hit/miss disagreement is excused when
the hit point lies within a few ulps of a triangle edge (the ray grazes a crack).
"""
import numpy as np


# Disagreeing rays examined for cracks at most (each costs one pass over the triangles).
MAX_EXAMINED = 4096


def _dist_to_edges(p, scene):
    """Distance from each point (K,3) to the nearest triangle edge of the scene (float64)."""
    a = np.concatenate([scene.v0, scene.v1, scene.v2]).astype(np.float64)
    b = np.concatenate([scene.v1, scene.v2, scene.v0]).astype(np.float64)
    ab = b - a
    out = np.empty(len(p))
    for i, q in enumerate(p):
        t = np.clip(((q - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-300), 0, 1)
        out[i] = np.sqrt((((a + t[:, None] * ab) - q) ** 2).sum(1)).min()
    return out


def hit_agreement(scene, o, d, t_ours, t_ref, rel=1e-4):
    """-> dict with the fraction of hit/miss agreement (cracks excused), of t within rel,
    the number of rays excused as cracks, and `disagree`: the rays that differ otherwise
    (hit/miss not excused, or t beyond rel)."""
    t_ours, t_ref = t_ours.ravel(), t_ref.ravel()
    h_o, h_r = np.isfinite(t_ours), np.isfinite(t_ref)
    dis = np.flatnonzero(h_o != h_r)
    scale = float(np.abs(scene.bounds).max())
    excused = 0
    if 0 < len(dis) <= MAX_EXAMINED:
        t_hit = np.where(h_o[dis], t_ours[dis], t_ref[dis]).astype(np.float64)
        p = o[dis].astype(np.float64) + d[dis].astype(np.float64) * t_hit[:, None]
        excused = int((_dist_to_edges(p, scene) < 1e-5 * scale).sum())
    both = h_o & h_r
    relerr = np.abs(t_ours[both] - t_ref[both]) / np.maximum(np.abs(t_ref[both]), 1e-30)
    return dict(hitmiss=1.0 - (len(dis) - excused) / len(t_ours), excused=excused,
                disagree=int(len(dis) - excused + (relerr > rel).sum()),
                t_within=float((relerr <= rel).mean()) if both.any() else 1.0,
                hits=int(both.sum()), max_rel=float(relerr.max()) if both.any() else 0.0)
