"""kd-tree builder: structural invariants, the closed-box leaf invariant, brute-force rays.

Run as a script for the Conference benchmark:  python tests/test_kdtree.py [path/to/conference.obj]
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine.accel import kdtree, kdtree_cpu  # noqa: E402
from engine.accel import LEAF, KdParams, KdTree, build_kdtree  # noqa: E402
from engine.accel.kdtree import node_boxes as kd_node_boxes  # noqa: E402

CONFERENCE = Path("/work/shared/scenes/conference/conference.obj")


# ----------------------------------------------------------------------------- scenes

def drop_degenerate(T: np.ndarray) -> np.ndarray:
    """Keep triangles of nonzero area (computed in float64 on their float32 vertices)."""
    T = T.astype(np.float32)
    T64 = T.astype(np.float64)
    n = np.cross(T64[:, 1] - T64[:, 0], T64[:, 2] - T64[:, 0])
    return T[np.abs(n).max(axis=1) > 0]


def random_soup(rng, n, size=0.05):
    c = rng.random((n, 1, 3))
    return drop_degenerate(c + size * rng.standard_normal((n, 3, 3)))


def load_obj(path) -> np.ndarray:
    """Minimal OBJ reader: 'v' and triangular 'f' lines (v, v/vt, v/vt/vn, v//vn) -> (N,3,3) float32."""
    verts, faces = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append(line.split()[1:4])
            elif line.startswith("f "):
                idx = [int(w.split("/")[0]) for w in line.split()[1:]]
                faces += [(idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1)]
    V = np.array(verts, np.float64).astype(np.float32)
    F = np.array(faces, np.int64)
    F = np.where(F > 0, F - 1, F + len(V))     # 1-based; negative = relative
    return V[F]


# ----------------------------------------------------------------------------- geometry oracles

def tri_box_overlap(T: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Separating-axis test (Akenine-Moeller) of triangles T (n,3,3) against closed boxes
    (n,3) pairwise, in float64.  Touching counts as overlapping; tol widens the box."""
    T = T.astype(np.float64)
    lo = lo.astype(np.float64) - tol
    hi = hi.astype(np.float64) + tol
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    sep = (T.min(axis=1) > hi).any(axis=1) | (T.max(axis=1) < lo).any(axis=1)   # box normals
    v = T - c[:, None, :]
    e = [v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]]
    axes = [np.cross(e[0], e[1])]                                               # triangle normal
    for ei in e:                                                                # 9 edge x box-axis
        for j in range(3):
            u = np.zeros(3)
            u[j] = 1.0
            axes.append(np.cross(u, ei))
    for ax in axes:
        p = np.einsum("nkc,nc->nk", v, ax)
        r = (h * np.abs(ax)).sum(axis=1)
        sep |= (p.min(axis=1) > r) | (p.max(axis=1) < -r)
    return ~sep


def moller_trumbore(o, d, T):
    """float64 two-sided ray/triangle distances (inf for a miss or t < 0).  Hits outside the
    triangle's bounding box are rejected: on slivers (tiny det) the barycentrics are noise."""
    T = T.astype(np.float64)
    e1, e2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    pv = np.cross(d, e2)
    det = (e1 * pv).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - T[:, 0]
        u = (s * pv).sum(axis=1) * inv
        q = np.cross(s, e1)
        v = (q * d).sum(axis=1) * inv
        t = (e2 * q).sum(axis=1) * inv
        ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0)
        p = o + np.where(ok, t, 0.0)[:, None] * d
    tol = 1e-9 * np.abs(T).max(axis=(1, 2))[:, None]
    ok &= ((p >= T.min(axis=1) - tol) & (p <= T.max(axis=1) + tol)).all(axis=1)
    return np.where(ok, t, np.inf)


def trace_tree(tree: KdTree, T: np.ndarray, o: np.ndarray, d: np.ndarray) -> float:
    """Front-to-back recursive traversal; a leaf accepts a hit only inside its [t_near, t_far],
    checked in position space (the hit point lies in the leaf's box, up to a tiny tolerance
    relative to the coordinates), which keeps the tolerance meaningful at any scale."""
    tol = 1e-9 * float(np.abs(tree.bounds).max())
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (tree.bounds[0] - o) / d
        t1 = (tree.bounds[1] - o) / d
    inside = (o >= tree.bounds[0]) & (o <= tree.bounds[1])
    if ((d == 0) & ~inside).any():
        return math.inf
    tmin = np.where(d == 0, -np.inf, np.minimum(t0, t1))
    tmax = np.where(d == 0, np.inf, np.maximum(t0, t1))
    t_near, t_far = max(tmin.max(), 0.0), tmax.min()
    if t_near > t_far:
        return math.inf

    def walk(node, tn, tf):
        info = int(tree.node_info[node])
        axis = info & 3
        if axis == LEAF:
            leaf = info >> 2
            ids = tree.leaf_tris[tree.leaf_begin[leaf]:tree.leaf_begin[leaf + 1]]
            t = moller_trumbore(o, d, T[ids])
            t = t[np.isfinite(t)]
            p = o + t[:, None] * d
            box = tree.leaf_bounds[leaf].astype(np.float64)
            t = t[((p >= box[0] - tol) & (p <= box[1] + tol)).all(axis=1)]
            return float(t.min()) if t.size else math.inf
        c, s = info >> 2, float(tree.node_split[node])
        if d[axis] == 0:
            if o[axis] != s:
                return walk(c if o[axis] < s else c + 1, tn, tf)
            return min(walk(c, tn, tf), walk(c + 1, tn, tf))
        ts = (s - o[axis]) / d[axis]
        below_first = o[axis] < s or (o[axis] == s and d[axis] <= 0)
        near, far = (c, c + 1) if below_first else (c + 1, c)
        if ts > tf or ts <= 0:
            return walk(near, tn, tf)
        if ts < tn:
            return walk(far, tn, tf)
        hit = walk(near, tn, ts)
        return hit if hit < math.inf else walk(far, ts, tf)

    return walk(0, t_near, t_far)


# ----------------------------------------------------------------------------- invariant checks

def node_boxes(tree: KdTree):
    """engine's node_boxes (lo, hi, depth per node), after checking the links it relies on."""
    info, split = tree.node_info, tree.node_split
    M = len(info)
    inner = np.flatnonzero((info & 3) != LEAF)
    c = info[inner] >> 2
    assert (c > inner).all() and (c + 1 < M).all(), "children must follow their parent, in range"
    parents = np.bincount(np.concatenate([c, c + 1]), minlength=M)
    assert parents[0] == 0 and (parents[1:] == 1).all(), "every node but the root has one parent"
    lo, hi, depth = kd_node_boxes(tree)
    k, s = info[inner] & 3, split[inner]
    assert ((lo[inner, k] < s) & (s < hi[inner, k])).all(), "split not strictly inside its node's box"
    assert (depth >= 0).all(), "every node is reachable from the root"
    return lo, hi, depth


def check_tree(tree: KdTree, T: np.ndarray, params: KdParams | None = None, tight_tol: float | None = None):
    params = params or KdParams()
    N = len(T)
    info = tree.node_info
    assert tree.node_split.dtype == np.float32 and info.dtype == np.int32
    assert tree.leaf_begin.dtype == np.int32 and tree.leaf_tris.dtype == np.int32
    assert tree.leaf_bounds.dtype == np.float32 and tree.bounds.dtype == np.float32
    assert tree.node_split.shape == info.shape and tree.bounds.shape == (2, 3)
    is_leaf = (info & 3) == LEAF
    L = int(is_leaf.sum())
    assert sorted(info[is_leaf] >> 2) == list(range(L)), "leaf ids are a permutation of 0..L-1"
    assert (tree.node_split[is_leaf] == 0).all()
    s_abs = np.abs(tree.node_split[~is_leaf])
    assert not ((s_abs > 0) & (s_abs < np.finfo(np.float32).tiny)).any(), "denormal split plane"
    assert tree.leaf_begin.shape == (L + 1,) and tree.leaf_bounds.shape == (L, 2, 3)
    assert tree.leaf_begin[0] == 0 and (np.diff(tree.leaf_begin) >= 0).all()
    assert tree.leaf_begin[-1] == len(tree.leaf_tris)
    assert ((tree.leaf_tris >= 0) & (tree.leaf_tris < N)).all()
    if N:
        assert (tree.bounds[0] == T.min(axis=(0, 1))).all() and (tree.bounds[1] == T.max(axis=(0, 1))).all()

    lo, hi, depth = node_boxes(tree)
    leaf_of = info[is_leaf] >> 2
    assert (tree.leaf_bounds[leaf_of, 0] == lo[is_leaf]).all(), "leaf_bounds = box from the splits"
    assert (tree.leaf_bounds[leaf_of, 1] == hi[is_leaf]).all()
    assert depth.max() <= params.resolved_max_depth(N) <= 32
    assert (tree.leaf_bounds[:, 0] >= tree.bounds[0]).all() and (tree.leaf_bounds[:, 1] <= tree.bounds[1]).all()

    # the leaves partition the root box: volumes (or areas of a flat scene) add up
    ext = tree.bounds[1].astype(np.float64) - tree.bounds[0]
    lext = tree.leaf_bounds[:, 1].astype(np.float64) - tree.leaf_bounds[:, 0]
    live = ext > 0
    if live.any():
        assert np.isclose(np.prod(lext[:, live], axis=1).sum(), np.prod(ext[live]), rtol=1e-9, atol=0)

    counts = np.diff(tree.leaf_begin)
    pairs = np.repeat(np.arange(L, dtype=np.int64), counts) * max(N, 1) + tree.leaf_tris
    assert np.unique(pairs).size == pairs.size, "a triangle listed twice in one leaf"
    s = tree.stats
    assert s["num_nodes"] == len(info) and s["num_leaves"] == L and s["triangles"] == N
    assert s["refs"] == len(tree.leaf_tris) and s["empty_leaves"] == int((counts == 0).sum())
    assert s["max_depth"] == depth.max()
    check_sah_stat(tree, params, lo, hi, is_leaf)

    # key invariant: a triangle touching a leaf's closed box is listed in that leaf
    if N and L:
        listed = np.zeros((L, N), bool)
        listed[np.repeat(np.arange(L), counts), tree.leaf_tris] = True
        li, ti = np.divmod(np.arange(L * N), N)
        for chunk in np.array_split(np.arange(L * N), max(1, L * N // 200_000)):
            a, b = li[chunk], ti[chunk]
            over = tri_box_overlap(T[b], tree.leaf_bounds[a, 0], tree.leaf_bounds[a, 1])
            missing = over & ~listed[a, b]
            assert not missing.any(), (f"triangle {b[missing][0]} touches leaf {a[missing][0]} "
                                       f"{tree.leaf_bounds[a[missing][0]].tolist()} but is not listed")
            if tight_tol is not None:           # perfect splits: every listed triangle touches its leaf
                scale = np.abs(tree.bounds).max() + ext.max()
                near = tri_box_overlap(T[b], tree.leaf_bounds[a, 0], tree.leaf_bounds[a, 1], tight_tol * scale)
                extra = listed[a, b] & ~near
                assert not extra.any(), f"triangle {b[extra][0]} listed in leaf {a[extra][0]} it misses"


def check_sah_stat(tree, params, lo, hi, is_leaf):
    """stats['sah_cost'] = (C_T sum_inner A + C_I sum_leaves N A) / A_root, recomputed here."""
    e = hi.astype(np.float64) - lo
    A = e[:, 0] * e[:, 1] + e[:, 1] * e[:, 2] + e[:, 2] * e[:, 0]
    if A[0] <= 0:
        return
    n = np.diff(tree.leaf_begin)[tree.node_info[is_leaf] >> 2]
    cost = (params.traversal_cost * A[~is_leaf].sum() + params.intersection_cost * (n * A[is_leaf]).sum()) / A[0]
    assert np.isclose(tree.stats["sah_cost"], cost, rtol=1e-9)


def check_rays(tree: KdTree, T: np.ndarray, rng, num_rays=60):
    lo, hi = tree.bounds.astype(np.float64)
    ext = np.maximum(hi - lo, 1e-3 * (np.abs(hi).max() + np.abs(lo).max() + 1e-30))
    for i in range(num_rays):
        o = lo + ext * rng.uniform(-0.2, 1.2, 3)
        if i % 3 == 0:                          # aim at a random triangle so most rays hit
            d = T[rng.integers(len(T))].astype(np.float64).mean(axis=0) - o
        else:
            d = rng.standard_normal(3)
        if i % 7 == 0:                          # axis-parallel components
            d[rng.integers(3)] = 0.0
        if not d.any():
            continue
        t_ref = moller_trumbore(o, d, T).min()
        t_tree = trace_tree(tree, T, o, d)
        if math.isinf(t_ref):
            assert math.isinf(t_tree), f"ray {o}, {d}: tree hit at {t_tree}, brute force misses"
        else:
            assert abs(t_tree - t_ref) <= 1e-7 * (abs(t_ref) + 1e-300) + 1e-300 or t_tree == t_ref, \
                f"ray {o}, {d}: tree {t_tree} vs brute force {t_ref}"


# ----------------------------------------------------------------------------- tests

def test_params_defaults_and_validation():
    p = KdParams()
    assert (p.traversal_cost, p.intersection_cost, p.empty_bonus, p.max_depth) == (1.0, 1.5, 0.2, 0)
    assert KdParams.from_params({}) == p
    assert KdParams.from_params({"intersection_cost": 3, "max_depth": 20}).intersection_cost == 3.0
    with pytest.raises(ValueError, match="unknown"):
        KdParams.from_params({"intersect_cost": 2.0})
    for bad in ({"empty_bonus": 1.0}, {"empty_bonus": -0.1}, {"max_depth": 49}, {"max_depth": -1},
                {"traversal_cost": 0}, {"intersection_cost": float("nan")}, {"min_leaf_size": -1},
                {"max_depth": 2.5}, {"perfect_splits": "yes"}, {"threads": -1}):
        with pytest.raises(ValueError):
            KdParams.from_params(bad)
    assert p.resolved_max_depth(1) == 8
    assert p.resolved_max_depth(1024) == 21          # round(8 + 1.3 * 10)
    assert p.resolved_max_depth(10 ** 9) == 32       # capped by the traversal stack
    assert KdParams(max_depth=5).resolved_max_depth(10 ** 6) == 5
    assert KdParams(max_depth=40).resolved_max_depth(10 ** 6) == 40  # set: deeper than the stack


def test_empty_and_single_triangle():
    z = np.zeros((0, 3), np.float32)
    tree = build_kdtree(z, z, z)
    assert tree.node_info.tolist() == [LEAF] and tree.leaf_begin.tolist() == [0, 0]
    T = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32)
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2])
    check_tree(tree, T)
    assert tree.leaf_tris.tolist() == [0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_soup_invariants_and_rays(seed):
    rng = np.random.default_rng(seed)
    T = random_soup(rng, 300, size=[0.02, 0.1, 0.3][seed])
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2])
    check_tree(tree, T, tight_tol=1e-6)
    check_rays(tree, T, rng, num_rays=150)


def test_no_perfect_splits_still_conservative():
    rng = np.random.default_rng(5)
    T = random_soup(rng, 300, size=0.2)
    p = KdParams(perfect_splits=False)
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2], p)
    check_tree(tree, T, p)
    check_rays(tree, T, rng)
    # clipping tightens the references' boxes (and drops them from cells they miss): a cheaper tree
    perfect = build_kdtree(T[:, 0], T[:, 1], T[:, 2])
    assert perfect.stats["sah_cost"] < tree.stats["sah_cost"]


def test_threads_do_not_change_the_tree(monkeypatch):
    monkeypatch.setattr(kdtree_cpu, "_MIN_CHUNK", 16)   # chunk the clipping of these few straddlers too
    rng = np.random.default_rng(9)
    T = random_soup(rng, 3000, size=0.05)
    a = build_kdtree(T[:, 0], T[:, 1], T[:, 2], KdParams(threads=1))
    b = build_kdtree(T[:, 0], T[:, 1], T[:, 2], KdParams(threads=3))
    for name in ("node_split", "node_info", "leaf_begin", "leaf_tris", "leaf_bounds", "bounds"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.stats["params"] == b.stats["params"]


def test_sah_beats_single_leaf():
    rng = np.random.default_rng(7)
    T = random_soup(rng, 3000, size=0.01)
    p = KdParams()
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2], p)
    assert tree.stats["sah_cost"] < 0.05 * p.intersection_cost * len(T)
    lo, hi, _ = node_boxes(tree)
    check_sah_stat(tree, p, lo, hi, (tree.node_info & 3) == LEAF)
    assert tree.stats["num_leaves"] > 100


def test_termination_rules():
    rng = np.random.default_rng(3)
    T = random_soup(rng, 500, size=0.05)
    for p in (KdParams(max_depth=3), KdParams(min_leaf_size=50), KdParams(intersection_cost=1e-3)):
        tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2], p)
        check_tree(tree, T, p)
    assert build_kdtree(T[:, 0], T[:, 1], T[:, 2], KdParams(max_depth=3)).stats["max_depth"] <= 3
    # C_I tiny against C_T (lambda C_T > C_I N): splitting never pays
    assert build_kdtree(T[:, 0], T[:, 1], T[:, 2], KdParams(intersection_cost=1e-3)).stats["num_nodes"] == 1


def test_wall_is_cut_off_with_empty_space():
    """A box of small triangles beside a wall: the SAH cuts the wall off into empty space of
    its own, but never into a cell thinner than min_cell (restart traversals skip cells whose
    extent along a ray rounds to zero in t)."""
    rng = np.random.default_rng(4)
    blob = random_soup(rng, 400, size=0.01) * np.float32(0.3) + np.float32(0.6)
    wall = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]]], np.float32)
    T = np.concatenate([wall, blob])
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2])
    check_tree(tree, T, tight_tol=1e-6)
    counts = np.diff(tree.leaf_begin)
    owners = np.repeat(np.arange(tree.stats["num_leaves"]), counts)
    wall_leaves = np.unique(owners[tree.leaf_tris < 2])
    diag = float(np.linalg.norm(tree.bounds[1].astype(np.float64) - tree.bounds[0]))
    mixed = [lf for lf in wall_leaves
             if (tree.leaf_tris[tree.leaf_begin[lf]:tree.leaf_begin[lf + 1]] >= 2).any()]
    assert not mixed, "wall triangles should end up in leaves of their own"
    extent = tree.leaf_bounds[:, 1].astype(np.float64) - tree.leaf_bounds[:, 0]
    assert (extent >= KdParams().min_cell * diag).all(), "no cell thinner than min_cell"


def test_save_load_roundtrip(tmp_path):
    rng = np.random.default_rng(11)
    T = random_soup(rng, 200)
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2])
    path = tmp_path / "tree.kd"
    tree.save(path)
    assert path.exists()
    back = KdTree.load(path)
    for name in ("node_split", "node_info", "leaf_begin", "leaf_tris", "leaf_bounds", "bounds"):
        a, b = getattr(tree, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert back.stats == tree.stats
    old = tmp_path / "old.npz"                  # files of another format version are refused
    with np.load(path) as f:
        np.savez(old, **{**dict(f), "format_version": np.int32(kdtree._FORMAT_VERSION - 1)})
    with pytest.raises(ValueError, match="format"):
        KdTree.load(old)


def test_input_validation():
    v = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError):
        build_kdtree(v, v, np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError):
        build_kdtree(v[:, :2], v[:, :2], v[:, :2])
    bad = v.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        build_kdtree(bad, v, v)


@st.composite
def adversarial_scenes(draw):
    """Triangle soups built to hit the builder's corner cases, on a coarse grid so that
    coordinates coincide, with some coordinates moved by one float32 ulp (next to the
    candidate planes), scaled to tiny or huge magnitudes."""
    seed = draw(st.integers(0, 2 ** 32 - 1))
    kinds = draw(st.lists(st.sampled_from(["grid", "axis_aligned", "fan", "duplicates", "big"]),
                          min_size=1, max_size=3))
    flat_axis = draw(st.sampled_from([None, None, 0, 1, 2]))
    scale = draw(st.sampled_from([1.0, 1e-6, 1e6, 3e-30, 1e30]))
    offset = draw(st.sampled_from([0.0, 0.0, -2.5, 1000.0]))
    n = draw(st.integers(1, 40))
    rng = np.random.default_rng(seed)
    grid = lambda *shape: rng.integers(0, 5, shape).astype(np.float64)   # noqa: E731
    parts = []
    for kind in kinds:
        if kind == "grid":
            parts.append(grid(n, 3, 3))
        elif kind == "axis_aligned":            # triangles lying in candidate planes
            T = grid(n, 3, 3)
            ax = rng.integers(0, 3, n)
            T[np.arange(n), :, ax] = grid(n)[:, None]
            parts.append(T)
        elif kind == "fan":                     # many triangles sharing a vertex
            T = grid(n, 3, 3)
            T[:, 0] = grid(3)
            parts.append(T)
        elif kind == "duplicates":
            T = grid(max(1, n // 4), 3, 3)
            parts.append(np.repeat(T, 4, axis=0))
        else:                                   # triangles spanning most of the scene
            parts.append(rng.uniform(-0.5, 4.5, (max(1, n // 8), 3, 3)))
    T = np.concatenate(parts)
    if flat_axis is not None:
        T[:, :, flat_axis] = 1.0
    T = (T * scale + offset * scale).astype(np.float32)
    ulp = rng.integers(-1, 2, T.shape)          # nudge some coordinates by one ulp
    T = np.where(ulp > 0, np.nextafter(T, np.float32(np.inf)),
                 np.where(ulp < 0, np.nextafter(T, np.float32(-np.inf)), T))
    if flat_axis is not None:
        T[:, :, flat_axis] = T[0, 0, flat_axis]
    p = KdParams(min_leaf_size=draw(st.sampled_from([0, 1, 3])),
                 empty_bonus=draw(st.sampled_from([0.0, 0.2, 0.5])),
                 max_depth=draw(st.sampled_from([0, 0, 4, 32])),
                 perfect_splits=draw(st.booleans()))
    return drop_degenerate(T), p, seed


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(adversarial_scenes())
def test_adversarial_invariants(scene):
    T, p, seed = scene
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2], p)
    check_tree(tree, T, p, tight_tol=1e-6 if p.perfect_splits else None)
    if len(T):
        check_rays(tree, T, np.random.default_rng(seed), num_rays=20)


@pytest.mark.slow
@pytest.mark.skipif(not (CONFERENCE.exists() and os.environ.get("PHOTONBENCH_SLOW")),
                    reason="set PHOTONBENCH_SLOW=1 (needs the Conference scene)")
def test_conference_structure():
    T = drop_degenerate(load_obj(CONFERENCE))
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2])
    lo, hi, depth = node_boxes(tree)
    assert depth.max() <= 32
    rng = np.random.default_rng(0)
    tmin, tmax = T.min(axis=1), T.max(axis=1)
    for leaf in rng.choice(tree.stats["num_leaves"], 200, replace=False):   # closed-box invariant
        blo, bhi = tree.leaf_bounds[leaf]
        near = np.flatnonzero((tmin <= bhi).all(axis=1) & (tmax >= blo).all(axis=1))
        over = near[tri_box_overlap(T[near], np.tile(blo, (near.size, 1)), np.tile(bhi, (near.size, 1)))]
        listed = tree.leaf_tris[tree.leaf_begin[leaf]:tree.leaf_begin[leaf + 1]]
        assert np.isin(over, listed).all(), f"leaf {leaf} misses triangles touching its box"
    check_rays(tree, T, rng, num_rays=50)


def _benchmark(path):
    import json
    import time
    t0 = time.perf_counter()
    T = load_obj(path)
    n_all = len(T)
    T = drop_degenerate(T)
    print(f"{path}: {n_all} triangles, {len(T)} with nonzero area (read in {time.perf_counter() - t0:.1f} s)")
    tree = build_kdtree(T[:, 0], T[:, 1], T[:, 2], progress=True)
    stats = {k: v for k, v in tree.stats.items() if k != "params"}
    print(json.dumps(stats, indent=1))


if __name__ == "__main__":
    _benchmark(sys.argv[1] if len(sys.argv) > 1 else CONFERENCE)
