"""Ropes (Popov et al. 2007): the rope builder's invariants, and the stackless walk agreeing
100% with local-stack/uber in every layout on rays made to hit the corner cases of a rope
walk (planes, edges and corners of leaves, axis-parallel rays, origins inside the scene or
on a split plane, short t_max, any-hit rays). test_strategies.py runs ropes with the other
pairs on the built-in scenes and on its hypothesis rays.
"""
import time

import numpy as np
import pytest
import warp as wp
from hypothesis import HealthCheck, given, settings
from test_kdtree import adversarial_scenes, random_soup
from test_strategies import adversarial_scene, differences, trace

from engine.accel import LEAF, build_kdtree, node_boxes
from engine.accel.ropes import build_ropes
from engine.layouts import get_layout, valid_pairs
from engine.scene import Scene, load_scene
from engine.timing import StageTimer
from engine.tracer import Tracer
from engine.traversal.common import make_side

LAYOUTS = ("uber", "split", "multipass", "wavefront")


# ----------------------------------------------------------------------------- the builder

def ropes_reference(tree) -> np.ndarray:
    """The paper's recursive ProcessNode / Optimize, node by node (the oracle for the
    level-by-level numpy version)."""
    info, split = tree.node_info, tree.node_split
    lo, hi, _ = node_boxes(tree)
    out = np.full((len(tree.leaf_begin) - 1, 6), -1, np.int64)

    def optimise(r, f, nlo, nhi):
        while r >= 0 and (info[r] & 3) != LEAF:
            k, c, p = info[r] & 3, info[r] >> 2, split[r]
            if k == f // 2:
                r = c if f % 2 else c + 1
            elif p >= nhi[k]:
                r = c
            elif p <= nlo[k]:
                r = c + 1
            else:
                break
        return r

    todo = [(0, [-1] * 6)]
    while todo:
        node, rs = todo.pop()
        rs = [optimise(r, f, lo[node], hi[node]) for f, r in enumerate(rs)]
        if (info[node] & 3) == LEAF:
            out[info[node] >> 2] = rs
            continue
        k, c = info[node] & 3, info[node] >> 2
        below, above = list(rs), list(rs)
        below[2 * k + 1] = c + 1
        above[2 * k] = c
        todo += [(c, below), (c + 1, above)]
    return out


def check_ropes(tree) -> np.ndarray:
    """Every rope's target holds the whole face in its closed box and lies across it; -1
    exactly on the scene box; the target is the smallest such node (neither child holds it)."""
    ropes = build_ropes(tree)
    L = len(tree.leaf_begin) - 1
    assert ropes.shape == (L, 6) and ropes.dtype == np.int32
    np.testing.assert_array_equal(ropes, ropes_reference(tree))
    info = tree.node_info
    lo, hi, _ = node_boxes(tree)
    blo, bhi = tree.bounds
    for f in range(6):
        a, up = f // 2, f % 2
        flo, fhi = tree.leaf_bounds[:, 0].copy(), tree.leaf_bounds[:, 1].copy()
        plane = (fhi if up else flo)[:, a].copy()
        flo[:, a] = fhi[:, a] = plane
        r = ropes[:, f].astype(np.int64)
        on_box = plane == (bhi[a] if up else blo[a])
        np.testing.assert_array_equal(r < 0, on_box, err_msg=f"face {f}: -1 exactly on the scene box")
        ok = r >= 0
        r, flo, fhi, plane = r[ok], flo[ok], fhi[ok], plane[ok]

        def holds(n):
            return (lo[n] <= flo).all(1) & (hi[n] >= fhi).all(1)

        assert holds(r).all(), f"face {f}: a rope target misses part of the face"
        np.testing.assert_array_equal((lo if up else hi)[r, a], plane, err_msg=f"face {f}: target not across it")
        c = np.where((info[r] & 3) != LEAF, info[r] >> 2, -1).astype(np.int64)
        inner = c >= 0
        for child in (c, c + 1):
            assert not (inner & holds(np.maximum(child, 0))).any(), \
                f"face {f}: rope not optimised (a child of its target holds the whole face)"
    return ropes


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ropes_random_soup(seed):
    rng = np.random.default_rng(seed)
    T = random_soup(rng, 400, size=[0.02, 0.1, 0.3][seed])
    ropes = check_ropes(build_kdtree(T[:, 0], T[:, 1], T[:, 2]))
    assert (ropes >= 0).any()


def test_ropes_adversarial_scene():
    s = adversarial_scene()
    check_ropes(build_kdtree(s.v0, s.v1, s.v2))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(adversarial_scenes())
def test_ropes_adversarial_trees(scene):
    """test_kdtree's corner cases: flat scenes and cells, duplicates, tiny and huge scales."""
    T, p, _ = scene
    check_ropes(build_kdtree(T[:, 0], T[:, 1], T[:, 2], p))


def test_ropes_single_leaf_and_empty():
    z = np.zeros((0, 3), np.float32)
    assert build_ropes(build_kdtree(z, z, z)).tolist() == [[-1] * 6]
    T = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32)
    assert (build_ropes(build_kdtree(T[:, 0], T[:, 1], T[:, 2])) == -1).all()


def test_ropes_build_is_fast():
    """Level by level in numpy: chairs-16 (26K leaves) in ~0.05 s, Conference (554K) in under 1 s."""
    s = load_scene("chairs-16", 8, 8)
    tree = build_kdtree(s.v0, s.v1, s.v2)
    t0 = time.perf_counter()
    build_ropes(tree)
    assert time.perf_counter() - t0 < 2.0


# ----------------------------------------------------------------------------- the walk

def test_ropes_runs_in_every_layout():
    assert {lay for a, lay in valid_pairs() if a == "ropes"} == set(LAYOUTS)


def _tracers(scene, kd_params=None):
    return {a: Tracer(scene, a, "cpu", kd_params=kd_params) for a in ("local-stack", "ropes")}


@pytest.fixture(scope="module")
def adv():
    return _tracers(adversarial_scene())


@pytest.fixture(scope="module")
def soup():
    T = random_soup(np.random.default_rng(7), 300, size=0.1)
    return _tracers(Scene.from_triangles(T, "soup"))


def _unit(d):
    n = np.linalg.norm(d, axis=1, keepdims=True)
    d = np.where(n > 1e-6, d / np.maximum(n, 1e-30), [0.3, -0.5, 0.8] / np.linalg.norm([0.3, -0.5, 0.8]))
    return d.astype(np.float32)


def corner_case_rays(tree, rng, n=120):
    """-> {kind: (o, d)} built from the tree's own planes and leaf boxes."""
    info, split = tree.node_info, tree.node_split
    lo, hi, _ = node_boxes(tree)
    blo, bhi = tree.bounds.astype(np.float64)
    ext = bhi - blo
    inner = np.flatnonzero((info & 3) != LEAF)
    inner = rng.choice(inner, n) if inner.size else np.zeros(n, np.int64)
    leaves = rng.integers(0, len(tree.leaf_begin) - 1, n)
    corner = np.where(rng.random((n, 3)) < 0.5, tree.leaf_bounds[leaves, 0], tree.leaf_bounds[leaves, 1])
    k = np.where((info[inner] & 3) == LEAF, 0, info[inner] & 3)  # a one-leaf tree: any axis
    rows = np.arange(n)
    in_node = (lo[inner] + rng.random((n, 3)) * (hi[inner] - lo[inner])).astype(np.float32)
    in_node[rows, k] = split[inner]                                  # exactly on the node's split plane
    rand_d = rng.standard_normal((n, 3))
    axis_d = np.zeros((n, 3))
    axis_d[rows, rng.integers(0, 3, n)] = rng.choice([-1.0, 1.0], n)
    in_plane = rand_d.copy()
    in_plane[rows, k] = 0.0
    in_plane_axis = np.zeros((n, 3))
    in_plane_axis[rows, (k + rng.integers(1, 3, n)) % 3] = rng.choice([-1.0, 1.0], n)
    inside = blo + rng.random((n, 3)) * ext
    outside = blo + (rng.random((n, 3)) * 3 - 1) * ext
    # a leaf edge: two coordinates on the leaf's planes, running along the third axis
    edge = corner.astype(np.float64).copy()
    free = rng.integers(0, 3, n)
    edge[rows, free] = (tree.leaf_bounds[leaves, 0] + rng.random((n, 3)) * (tree.leaf_bounds[leaves, 1]
                                                                          - tree.leaf_bounds[leaves, 0]))[rows, free]
    along = np.zeros((n, 3))
    along[rows, free] = rng.choice([-1.0, 1.0], n)
    diag = rng.choice([-1.0, 1.0], (n, 3))
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    return {
        "in split plane": (in_node, _unit(in_plane)),
        "origin on split plane": (in_node, _unit(rand_d)),
        "axis-parallel from inside": (f32(inside), _unit(axis_d)),
        "axis-parallel in split plane": (in_node, _unit(in_plane_axis)),
        "along leaf edges": (f32(edge), _unit(along)),
        "from leaf corners, diagonal": (f32(corner), _unit(diag)),
        "at leaf corners": (f32(outside), _unit(corner - outside.astype(np.float32))),
        "at leaf corners, from inside": (f32(inside), _unit(corner - inside.astype(np.float32))),
        "random from inside": (f32(inside), _unit(rand_d)),
        "random from outside": (f32(outside), _unit(rand_d)),
    }


def check_ropes_agree(tracers, o, d, t_max, what):
    ref_tr, tr = tracers["local-stack"], tracers["ropes"]
    for kind in ("closest", "any"):
        ref = trace(ref_tr, "uber", o, d, t_max, kind)
        for layout in LAYOUTS:
            t, prim = trace(tr, layout, o, d, t_max, kind)
            bad = differences(t, prim, *ref, kind, ref_tr.scene, o, d)
            assert len(bad) == 0, (f"ropes/{layout} {kind}: {len(bad)}/{len(o)} rays differ ({what}); first "
                                   f"o={o[bad[0]].tolist()} d={d[bad[0]].tolist()} t={t[bad[0]]} vs {ref[0][bad[0]]} "
                                   f"prim={prim[bad[0]]} vs {ref[1][bad[0]]}")


@pytest.mark.parametrize("scene", ["adv", "soup"])
def test_ropes_agree_on_corner_case_rays(scene, request):
    tracers = request.getfixturevalue(scene)
    tree = tracers["ropes"].tree
    rng = np.random.default_rng(3)
    rays = corner_case_rays(tree, rng)
    o = np.concatenate([r[0] for r in rays.values()])
    d = np.concatenate([r[1] for r in rays.values()])
    diag = float(np.linalg.norm(tree.bounds[1] - tree.bounds[0]))
    check_ropes_agree(tracers, o, d, np.full(len(o), 3e38, np.float32), f"{scene}, t_max inf")
    # t_max limits: shadow-ray-like segments that end anywhere, also inside a leaf or on a plane
    check_ropes_agree(tracers, o, d, (rng.random(len(o)) * diag).astype(np.float32), f"{scene}, random t_max")
    assert capped_rays(tracers["ropes"], o, d, np.full(len(o), 3e38, np.float32)) == 0


def test_ropes_agree_on_camera_and_shadow_rays(adv):
    scene = adv["local-stack"].scene
    o, d = scene.camera.pixel_centre_rays()
    check_ropes_agree(adv, o, d, np.full(len(o), 3e38, np.float32), "primary")
    t, _ = trace(adv["local-stack"], "uber", o, d, np.full(len(o), 3e38, np.float32), "closest")
    hit = np.isfinite(t)
    p = (o[hit] + d[hit] * t[hit, None] * 0.999).astype(np.float32)
    sd = scene.point_pos[0] - p
    dist = np.linalg.norm(sd, axis=1)
    check_ropes_agree(adv, p, (sd / dist[:, None]).astype(np.float32), dist.astype(np.float32), "shadow")


def test_ropes_counters():
    tr = Tracer(load_scene("cornell-glass", 32, 32), "ropes", "cpu")
    c = tr.trace_primary(stats=True)["counters"]
    nodes, leaves, tris, restarts, overflows, max_depth = c.T
    assert (leaves >= 1).mean() > 0.5 and nodes.sum() > 0 and tris.sum() > 0  # rays missing the box: 0
    assert restarts.max() == overflows.max() == max_depth.max() == 0
    ref = Tracer(tr.scene, "local-stack", "cpu").trace_primary()
    out = tr.trace_primary()
    np.testing.assert_array_equal(out["prim"], ref["prim"])


def test_other_strategies_carry_dummy_ropes():
    tr = Tracer(adversarial_scene(), "local-stack", "cpu")
    assert tr.accel.ropes.shape == (1,) and tr.accel.leaf_box.shape == (1,)
    r = Tracer(adversarial_scene(), "ropes", "cpu")
    assert r.accel.ropes.shape == (6 * (len(r.tree.leaf_begin) - 1),)
    assert r.accel.leaf_box.shape == (2 * (len(r.tree.leaf_begin) - 1),)


def _leaf_nodes(tree):
    info = tree.node_info
    is_leaf = (info & 3) == LEAF
    out = np.empty(len(tree.leaf_begin) - 1, np.int32)
    out[info[is_leaf] >> 2] = np.flatnonzero(is_leaf)
    return out


def unoptimised_ropes(tree) -> np.ndarray:
    """Each rope lifted to the largest node still across its face: the ropes without the
    paper's push-down (the sibling where the face was made)."""
    info = tree.node_info
    lo, hi, _ = node_boxes(tree)
    parent = np.full(len(info), -1, np.int64)
    inner = np.flatnonzero((info & 3) != LEAF)
    parent[info[inner] >> 2] = parent[(info[inner] >> 2) + 1] = inner
    ropes = build_ropes(tree).astype(np.int64)
    for f in range(6):
        a, up = f // 2, f % 2
        plane = tree.leaf_bounds[:, 1 if up else 0, a]
        r = ropes[:, f]
        while True:
            p = parent[np.maximum(r, 0)]
            lift = (r >= 0) & (p >= 0) & ((lo if up else hi)[np.maximum(p, 0), a] == plane)
            if not lift.any():
                break
            r[lift] = p[lift]
    return ropes.astype(np.int32)


def test_unoptimised_ropes_agree():
    """Any node across the face that holds it is a valid rope: the walk descends further from
    the lifted ropes and finds the same hits."""
    tracers = _tracers(adversarial_scene())
    tr = tracers["ropes"]
    lifted = unoptimised_ropes(tr.tree)
    assert (lifted != build_ropes(tr.tree)).any()
    tr.accel.ropes = wp.array(lifted.ravel(), dtype=wp.int32, device="cpu")
    rays = corner_case_rays(tr.tree, np.random.default_rng(5), 60)
    o = np.concatenate([r[0] for r in rays.values()])
    d = np.concatenate([r[1] for r in rays.values()])
    check_ropes_agree(tracers, o, d, np.full(len(o), 3e38, np.float32), "unoptimised ropes")


def test_step_cap_ends_a_rope_cycle():
    """Ropes that lead back into the same leaf would loop for ever: the step cap ends the
    walk (and counts an overflow) in the fused walk and in multipass."""
    tr = Tracer(adversarial_scene(), "ropes", "cpu")
    good = tr.trace_primary(stats=True)
    assert good["counters"][:, 4].max() == 0
    tr.accel.ropes = wp.array(np.repeat(_leaf_nodes(tr.tree), 6), dtype=wp.int32, device="cpu")
    bad = tr.trace_primary(stats=True)
    assert bad["counters"][:, 4].max() == 1 and bad["counters"][:, 1].max() >= len(tr.tree.leaf_begin) - 1
    o, d = tr.scene.camera.pixel_centre_rays()
    trace(tr, "multipass", o, d, np.full(len(o), 3e38, np.float32), "closest")  # returns


def capped_rays(tracer, o, d, t_max) -> int:
    """Rays the fused walk cut off at its step cap (its `overflows` counter)."""
    side = make_side(len(o), True, 0, "cpu")
    arr = lambda a, dt: wp.array(np.ascontiguousarray(a), dtype=dt, device="cpu")  # noqa: E731
    get_layout("uber").trace(tracer, arr(o, wp.vec3), arr(d, wp.vec3), arr(t_max, wp.float32), "closest",
                             StageTimer("cpu", enabled=False), stats=True, side=side)
    return int(side.counters.numpy()[:, 4].sum())


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the camera of a 1e30-sized scene
@settings(max_examples=15, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(adversarial_scenes())
def test_ropes_agree_on_adversarial_trees(scene):
    """test_kdtree's corner-case trees (flat scenes and cells, tiny and huge scales) with
    rays built from their planes and leaf boxes; no ray may hit the step cap."""
    T, p, seed = scene
    if not len(T):
        return
    tracers = _tracers(Scene.from_triangles(T, "adversarial-tree"), p)
    rays = corner_case_rays(tracers["ropes"].tree, np.random.default_rng(seed), 20)
    o = np.concatenate([r[0] for r in rays.values()])
    d = np.concatenate([r[1] for r in rays.values()])
    t_max = np.full(len(o), 3e38, np.float32)
    check_ropes_agree(tracers, o, d, t_max, "adversarial tree")
    assert capped_rays(tracers["ropes"], o, d, t_max) == 0


# ----------------------------------------------------------------------------- origin leaf

def test_leaf_holding_finds_the_leaf_or_none(adv):
    from engine.traversal.common import leaf_holding
    tree = adv["ropes"].tree
    rng = np.random.default_rng(11)
    box = tree.leaf_bounds
    for leaf in rng.integers(0, len(tree.leaf_begin) - 1, 40):
        lo, hi = box[leaf].astype(np.float64)
        if not (hi > lo).all():
            continue  # a flat leaf holds no point strictly inside
        p = (lo + (0.25 + 0.5 * rng.random(3)) * (hi - lo)).astype(np.float32)
        node, blo, bhi = leaf_holding(tree, p)
        assert (tree.node_info[node] & 3) == LEAF and tree.node_info[node] >> 2 == leaf
        np.testing.assert_array_equal(np.stack([blo, bhi]), box[leaf])
        q = p.copy()
        q[0] = box[leaf, 0, 0]  # on the leaf's face: no leaf holds it strictly inside
        assert leaf_holding(tree, q) is None
    assert leaf_holding(tree, tree.bounds[1] + 1.0) is None
    inner = np.flatnonzero((tree.node_info & 3) != LEAF)[0]
    p = tree.bounds.mean(0).astype(np.float32)
    p[tree.node_info[inner] & 3] = tree.node_split[inner]  # on the root's split plane
    assert leaf_holding(tree, p) is None


@pytest.fixture(scope="module")
def adv_origin_leaf():
    """The adversarial scene seen by a camera inside its box (as Conference's is), not outside, and
    its point light moved inside as well."""
    import dataclasses

    from engine.camera import Camera, look_at
    scene = adversarial_scene()
    lo, hi = scene.bounds
    eye = lo + np.array([0.413, 0.377, 0.561]) * (hi - lo)
    light = (lo + np.array([0.587, 0.823, 0.419]) * (hi - lo)).astype(np.float32)
    scene = dataclasses.replace(scene, camera=Camera(look_at(eye, eye + [0.3, -0.2, -1.0], [0, 1, 0]), 70.0, 32, 32),
                                point_pos=light[None])
    return {"local-stack": Tracer(scene, "local-stack", "cpu"), "ropes": Tracer(scene, "ropes", "cpu"),
            "ropes-origin": Tracer(scene, "ropes", "cpu", strategy_params={"origin_leaf": True})}


def test_origin_leaf_none_for_a_camera_outside_the_scene(adv):
    tr = Tracer(adv["ropes"].scene, "ropes", "cpu", strategy_params={"origin_leaf": True})
    assert tr.accel.origin_node == -1


def test_origin_leaf_is_the_cameras_and_saves_the_descent(adv_origin_leaf):
    """The camera's rays start in its leaf: the same hits bit for bit, fewer node steps, the same leaves."""
    tr, plain = adv_origin_leaf["ropes-origin"], adv_origin_leaf["ropes"]
    node = tr.accel.origin_node
    assert node >= 0 and plain.accel.origin_node == -1 and (tr.tree.node_info[node] & 3) == LEAF
    a, b = tr.trace_primary(stats=True), plain.trace_primary(stats=True)
    np.testing.assert_array_equal(a["t"], b["t"])
    np.testing.assert_array_equal(a["prim"], b["prim"])
    np.testing.assert_array_equal(a["counters"][:, 1], b["counters"][:, 1])  # leaves
    assert a["counters"][:, 0].mean() < b["counters"][:, 0].mean()            # node steps


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_origin_leaf_rays_agree_in_every_layout(adv_origin_leaf, seed):
    """Rays from points strictly inside (and on the faces of) a chosen origin leaf, in random,
    axis-parallel and corner directions, closest and any hit, with t_max infinite and random: the
    walk that starts in the leaf agrees with ropes from the root bit for bit, and with local-stack."""
    from engine.traversal.common import entry_leaf
    tracers = adv_origin_leaf
    tr = tracers["ropes-origin"]
    tree, rng = tr.tree, np.random.default_rng(seed)
    box = tree.leaf_bounds.astype(np.float64)
    open_leaves = np.flatnonzero((box[:, 1] > box[:, 0]).all(1))
    saved = tr.accel.origin_node, tr.accel.origin_lo, tr.accel.origin_hi
    try:
        for leaf in rng.choice(open_leaves, 3):
            lo, hi = box[leaf]
            p = lo + (0.1 + 0.8 * rng.random(3)) * (hi - lo)
            tr.accel.origin_node, tr.accel.origin_lo, tr.accel.origin_hi = entry_leaf(tree, p.astype(np.float32))
            assert tr.accel.origin_node >= 0
            n = 64
            o = np.repeat(p[None], 3 * n, 0)
            o[n:2 * n] = lo + (0.001 + 0.998 * rng.random((n, 3))) * (hi - lo)    # anywhere inside
            o[2 * n:] = np.where(rng.random((n, 3)) < 0.5, lo, hi)                 # corners: the root
            corner = np.where(rng.random((3 * n, 3)) < 0.5, lo, hi)
            d = np.concatenate([rng.standard_normal((n, 3)), corner[n:2 * n] - o[n:2 * n],
                                np.eye(3)[rng.integers(0, 3, n)] * rng.choice([-1.0, 1.0], (n, 1))])
            o, d = o.astype(np.float32), _unit(d)
            diag = float(np.linalg.norm(tree.bounds[1] - tree.bounds[0]))
            for t_max in (np.full(len(o), 3e38, np.float32), (rng.random(len(o)) * diag).astype(np.float32)):
                for kind in ("closest", "any"):
                    for layout in LAYOUTS:
                        t, prim = trace(tr, layout, o, d, t_max, kind)
                        t_ref, p_ref = trace(tracers["ropes"], layout, o, d, t_max, kind)
                        np.testing.assert_array_equal(prim, p_ref, err_msg=f"{layout} {kind}")
                        np.testing.assert_array_equal(t, t_ref, err_msg=f"{layout} {kind}")
                check_ropes_agree({"local-stack": tracers["local-stack"], "ropes": tr}, o, d, t_max, "origin leaf")
    finally:
        tr.accel.origin_node, tr.accel.origin_lo, tr.accel.origin_hi = saved


def test_light_leaf_shadow_rays_agree(adv_origin_leaf):
    """Any-hit segments that end inside the point light's leaf, walked backwards from there: the
    same occluded/free answer as local-stack on shadow rays to the light and on random segments
    ending anywhere in that leaf or on its faces; hits keep t along the ray as given. Closest-hit
    rays and the split layout's recording walk are not reversed (same answers bit for bit)."""
    scene = adv_origin_leaf["local-stack"].scene
    ref = adv_origin_leaf["local-stack"]
    tr = Tracer(scene, "ropes", "cpu", strategy_params={"light_leaf": True, "origin_leaf": True})
    assert tr.accel.light_node >= 0 and not tr.strategy.exact_any_hit
    lo, hi = (np.asarray(v, np.float64) for v in (tr.accel.light_lo, tr.accel.light_hi))
    rng = np.random.default_rng(5)
    o, d = scene.camera.pixel_centre_rays()
    t, _ = trace(ref, "uber", o, d, np.full(len(o), 3e38, np.float32), "closest")
    hit = np.isfinite(t)
    p = (o[hit] + d[hit] * t[hit, None] * 0.999).astype(np.float32)
    n = 300
    start = scene.bounds[0] + rng.random((n, 3)) * (scene.bounds[1] - scene.bounds[0])
    end = lo + rng.random((n, 3)) * (hi - lo)
    end[: n // 4, 0] = lo[0]  # on a face of the light's leaf: walked forwards
    starts = np.concatenate([p, start]).astype(np.float64)
    ends = np.concatenate([np.repeat(scene.point_pos[:1], len(p), 0), end])
    seg = ends - starts
    dist = np.linalg.norm(seg, axis=1)
    so, sd, st = starts.astype(np.float32), (seg / dist[:, None]).astype(np.float32), dist.astype(np.float32)
    t_ref, p_ref = trace(ref, "uber", so, sd, st, "any")
    assert 0 < (p_ref >= 0).sum() < len(so)  # some occluded, some free
    for layout in LAYOUTS:
        ta, pa = trace(tr, layout, so, sd, st, "any")
        np.testing.assert_array_equal(pa >= 0, p_ref >= 0, err_msg=layout)
        assert ((ta > 0) & (ta <= st))[pa >= 0].all() and np.isinf(ta[pa < 0]).all()
        tc, pc = trace(tr, layout, so, sd, st, "closest")
        tcr, pcr = trace(ref, layout, so, sd, st, "closest")
        np.testing.assert_array_equal(pc, pcr, err_msg=layout)
        np.testing.assert_array_equal(tc, tcr, err_msg=layout)


def test_light_leaf_rows_validate_by_the_peer_rule():
    from harness.bench.rays import measure_rays
    row = measure_rays("cornell-box-point", 16, 16, "ropes", "uber", "any", "cpu", repeats=1, warmup=0,
                       strategy_params={"light_leaf": True})
    assert row["validated"] and row["validation"].startswith("hits vs") and "at most" in row["validation"]
    row = measure_rays("cornell-box-point", 16, 16, "ropes", "uber", "closest", "cpu", repeats=1, warmup=0,
                       strategy_params={"light_leaf": True})
    assert row["validated"] and "at most" not in row["validation"]
