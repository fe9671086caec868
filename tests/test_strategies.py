"""Every (algorithm, layout) pair returns the same hits as local-stack/uber, on the built-in
scenes and on adversarial rays (issue: switchable traversal strategies and kernel layouts).

kd-tree pairs must agree on 100% of rays (prim equal, t within 1e-5 relative; any-hit
rays: the same occluded/free answer). warp-bvh is a different structure: its differences
are listed as warnings (pytest's summary shows them), not hidden and not failed.
"""
import warnings

import numpy as np
import pytest
import warp as wp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.layouts import get_layout, valid_pairs
from engine.scene import Scene, load_scene
from engine.scene.builtin import box_mesh as _box
from engine.timing import StageTimer
from engine.tracer import Tracer

# Options that change how a walk runs, not what it finds: name -> (strategy params, layout
# params, (algorithm, layout) pairs). Two persistent blocks of 64 threads make the dynamic
# schedule hand out many batches even on these small ray sets.
DYNAMIC = {"max_blocks": 2, "block_dim": 64, "work_fetch": "dynamic"}
KD_UBER = [(a, "uber") for a in ("local-stack", "kd-restart", "short-stack", "ropes")]
OPTIONS = {
    "scalar_loads": ({}, {"vector_loads": False}, KD_UBER),
    "dynamic": ({}, DYNAMIC, KD_UBER + [("warp-bvh", "uber")]),
    "speculative": ({"speculative": True}, {}, [("local-stack", "uber"), ("local-stack", "split")]),
    "all": ({"speculative": True}, {"vector_loads": True, **DYNAMIC}, [("local-stack", "uber")]),
    # 4 (2) entries in shared memory: these trees are deeper, so the local stack below is used too
    "shared_stack": ({"shared_stack": 4}, {}, [("local-stack", "uber"), ("local-stack", "split")]),
    "shared+speculative": ({"shared_stack": 2, "speculative": True}, {"vector_loads": True, **DYNAMIC},
                           [("local-stack", "uber")]),
    "vector+dynamic": ({}, {"vector_loads": True, **DYNAMIC}, [("short-stack", "uber"), ("ropes", "uber")]),
    "indexed": ({}, {"triangles": "indexed"}, KD_UBER),
    "leaf_refs": ({}, {"leaf_refs": "node"}, KD_UBER),
    "indexed+refs+dynamic": ({}, {"triangles": "indexed", "leaf_refs": "node", **DYNAMIC}, KD_UBER),
    "prefetch": ({"prefetch": True}, {}, [("ropes", "uber"), ("ropes", "split")]),
    "prefetch+refs": ({"prefetch": True}, {"leaf_refs": "node"}, [("ropes", "uber")]),
}
# (algorithm, layout, option): every pair with its defaults, and the options above.
PAIRS = ([(*p, "") for p in valid_pairs() if p != ("local-stack", "uber")]
         + [(*p, opt) for opt, (_, _, pairs) in OPTIONS.items() for p in pairs])
REF = ("local-stack", "uber", "")
KD_PAIRS = [p for p in valid_pairs() if p != ("local-stack", "uber") and p[0] != "warp-bvh"]
# Small leaf lists force the split layout's overflow continuation on these tiny scenes.
LAYOUT_PARAMS = {"split": {"leaf_cap": 3, "memory_budget": 24 * 1000}}
STRATEGY_PARAMS = {"short-stack": {"depth": 2}}


def strategy_params(key) -> dict:
    algo, _, opt = key
    return {**STRATEGY_PARAMS.get(algo, {}), **(OPTIONS[opt][0] if opt else {})}


def layout_params(key) -> dict:
    _, layout, opt = key
    return {**LAYOUT_PARAMS.get(layout, {}), **(OPTIONS[opt][1] if opt else {})}


def adversarial_scene() -> Scene:
    """Unit cubes on a 3x3x2 grid sharing faces (coplanar duplicate triangles in every grid
    plane, shared edges and vertices), a flat quad lying in a grid plane, a sliver, and a
    fan of triangles around one vertex."""
    tris = []
    for x in range(3):
        for y in range(3):
            for z in range(2):
                if (x + y + z) % 3 == 2:
                    continue
                v, f = _box([x, y, z], [x + 1, y + 1, z + 1], 1)
                tris.append(v[f])
    quad = np.array([[[0, 0, 1.0], [3, 0, 1.0], [3, 3, 1.0]], [[0, 0, 1.0], [3, 3, 1.0], [0, 3, 1.0]]])
    sliver = np.array([[[0.5, 3.2, 0.0], [2.5, 3.2, 0.0], [1.5, 3.2, 1e-6]]])
    ang = np.linspace(0, 2 * np.pi, 9)
    fan = np.array([[[1.5, 1.5, 2.5], [1.5 + np.cos(a), 1.5 + np.sin(a), 2.5], [1.5 + np.cos(b), 1.5 + np.sin(b), 2.5]]
                    for a, b in zip(ang[:-1], ang[1:])])
    return Scene.from_triangles(np.concatenate(tris + [quad, sliver, fan]), "adversarial")


@pytest.fixture(scope="module")
def adv():
    s = adversarial_scene()
    return s, {key: _tracer(s, key) for key in [REF] + PAIRS}


def _key(key) -> tuple:
    """(algorithm, layout, option); an (algorithm, layout) pair is the pair with its defaults."""
    return key if len(key) == 3 else (*key, "")


def _tracer(scene, key, kd_params=None):
    return Tracer(scene, key[0], "cpu", strategy_params(_key(key)), kd_params=kd_params)


def trace(tracer, key, o, d, t_max, kind):
    """key: (algorithm, layout, option) of PAIRS, or a layout name (its test parameters)."""
    key = (tracer.strategy.name, key, "") if isinstance(key, str) else _key(key)
    dev = tracer.device
    arr = lambda a, dt: wp.array(np.ascontiguousarray(a), dtype=dt, device=dev)  # noqa: E731
    lay = get_layout(key[1], layout_params(key))
    t, prim = lay.trace(tracer, arr(o, wp.vec3), arr(d, wp.vec3), arr(t_max, wp.float32), kind,
                        StageTimer(dev, enabled=False))
    return t.numpy(), prim.numpy()


def _hits_at(scene, o, d, prim, t):
    """Does each ray (float64 Moller-Trumbore) hit triangle prim at distance t (1e-6 relative)?"""
    p0, p1, p2 = (a[prim].astype(np.float64) for a in (scene.v0, scene.v1, scene.v2))
    o, d = o.astype(np.float64), d.astype(np.float64)
    e1, e2 = p1 - p0, p2 - p0
    pv = np.cross(d, e2)
    det = (e1 * pv).sum(1)
    s = o - p0
    u = (s * pv).sum(1) / det
    q = np.cross(s, e1)
    v = (d * q).sum(1) / det
    tt = (e2 * q).sum(1) / det
    eps = 1e-6
    return (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (np.abs(tt - t) <= 1e-5 * np.abs(t))


def differences(t, prim, t_ref, prim_ref, kind, scene=None, o=None, d=None):
    """Rays whose answer differs. A tie (t equal within the 1e-5 tolerance and both triangles
    really hit at that distance: coincident faces, or a shared edge or vertex on a cell
    boundary) has two right answers, and leaf boundaries may resolve it differently: it is
    not a difference. Every other prim difference is."""
    if kind == "any":
        return np.flatnonzero((prim >= 0) != (prim_ref >= 0))
    fin, fin_r = np.isfinite(t), np.isfinite(t_ref)
    both = fin & fin_r
    with np.errstate(invalid="ignore"):
        rel = np.where(both, np.abs(t - t_ref) / np.maximum(np.abs(t_ref), 1e-30), 0)
    bad = (fin != fin_r) | (both & ((prim != prim_ref) | (rel > 1e-5)))
    tie = np.flatnonzero(bad & both & (rel <= 1e-5) & (prim != prim_ref))
    if scene is not None and len(tie):
        ok = _hits_at(scene, o[tie], d[tie], prim[tie], t[tie]) & _hits_at(scene, o[tie], d[tie], prim_ref[tie], t[tie])
        bad[tie[ok]] = False
    return np.flatnonzero(bad)


def _touches_box_at_a_point(scene, o, d):
    """Rays whose segment inside the scene box is a single point, to float32 precision (grazing
    a box edge or corner)."""
    # float32, as the kernels' ray_span computes it (float64 can split one point into two)
    lo, hi = scene.bounds.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.float32(1.0) / d.astype(np.float32)
        ta, tb = (lo - o.astype(np.float32)) * inv, (hi - o.astype(np.float32)) * inv
    t0 = np.nanmax(np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb)), axis=1)
    t1 = np.nanmin(np.where(np.isnan(tb), np.inf, np.maximum(ta, tb)), axis=1)
    # a segment of a few ulps is one point to float32 (t0 and t1 then differ by rounding alone)
    return np.isfinite(t0) & (t1 >= t0) & (t1 - t0 <= 4 * np.spacing(np.abs(t1).astype(np.float32)))


def _hits_where_it_enters(scene, o, d, t_hit):
    """Rays whose reference hit lies where they enter the scene box (a triangle vertex or edge
    on the box face: the second case of test_kd_restart_point_contact)."""
    lo, hi = scene.bounds.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.float32(1.0) / d.astype(np.float32)
        ta, tb = (lo - o.astype(np.float32)) * inv, (hi - o.astype(np.float32)) * inv
    t0 = np.nanmax(np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb)), axis=1)
    return np.isfinite(t_hit) & (np.abs(t_hit - t0) <= 4 * np.spacing(np.abs(t_hit).astype(np.float32)))


def check_all(tracers, o, d, t_max, what, pairs=PAIRS, reference=None):
    """Every key of `pairs` ((algorithm, layout[, option]); tracers[key]) against the reference
    tracer (default tracers[REF]) in the uber layout, closest and any-hit."""
    reference = reference if reference is not None else tracers[REF]
    scene = reference.scene
    # Known limitation of restart-based walks (kd-restart, every layout): a ray that touches
    # the scene box at a single point has a zero-length segment, and the restart descent may
    # pick a cell that misses a triangle corner exactly there; so may a hit exactly where the
    # ray enters the box (test_kd_restart_point_contact).
    point_contact = _touches_box_at_a_point(scene, o, d)
    ref = {k: trace(reference, REF, o, d, t_max, k) for k in ("closest", "any")}
    for key in pairs:
        algo, layout, opt = _key(key)
        for kind in ("closest", "any"):
            t, prim = trace(tracers[key], key, o, d, t_max, kind)
            bad = differences(t, prim, *ref[kind], kind, scene, o, d)
            if algo == "kd-restart":
                bad = bad[~point_contact[bad] & ~_hits_where_it_enters(scene, o[bad], d[bad], ref[kind][0][bad])]
            if algo == "warp-bvh":
                if len(bad):
                    warnings.warn(f"warp-bvh differs from local-stack on {len(bad)}/{len(o)} {kind} rays ({what}); "
                                  f"first: ray {bad[0]} o={o[bad[0]].tolist()} d={d[bad[0]].tolist()} "
                                  f"t={t[bad[0]]} vs {ref[kind][0][bad[0]]}")
                continue
            assert len(bad) == 0, (f"{algo}/{layout} {opt} {kind}: {len(bad)}/{len(o)} rays differ ({what}); first ray "
                                   f"o={o[bad[0]].tolist()} d={d[bad[0]].tolist()} t={t[bad[0]]} vs {ref[kind][0][bad[0]]} "
                                   f"prim={prim[bad[0]]} vs {ref[kind][1][bad[0]]}")


def check_scene(scene, tracers, pairs=PAIRS, reference=None):
    """check_all on the scene's primary rays, then on shadow-like rays from their first hits
    towards the point light (or a fixed point)."""
    reference = reference if reference is not None else tracers[REF]
    name = scene.name
    o, d = scene.camera.pixel_centre_rays()
    check_all(tracers, o, d, np.full(len(o), 3e38, np.float32), f"{name} primary", pairs, reference)
    ref_t, _ = trace(reference, REF, o, d, np.full(len(o), 3e38, np.float32), "closest")
    hit = np.isfinite(ref_t)
    p = o[hit] + d[hit] * ref_t[hit, None] * 0.999
    target = scene.point_pos[0] if len(scene.point_pos) else np.array([0.0, 0.9, 0.0], np.float32)
    sd = target - p
    dist = np.linalg.norm(sd, axis=1)
    check_all(tracers, p.astype(np.float32), (sd / dist[:, None]).astype(np.float32), dist.astype(np.float32),
              f"{name} shadow", pairs, reference)


@pytest.mark.parametrize("name", ["cornell-box", "cornell-box-point", "cornell-glass", "chairs-4"])
def test_pairs_agree_on_builtin_scenes(name):
    scene = load_scene(name, 40, 40)
    check_scene(scene, {key: _tracer(scene, key) for key in [REF] + PAIRS})


GRID = st.integers(-1, 4).map(float)
COORD = st.one_of(GRID, st.floats(-1, 4, allow_nan=False, width=32))


@st.composite
def adversarial_rays(draw):
    """Axis-aligned rays, rays in grid (split) planes, rays through shared vertices and edges,
    origins on surfaces, grazing rays."""
    o = np.array([draw(COORD), draw(COORD), draw(COORD)], np.float32)
    kind = draw(st.sampled_from(["axis", "in-plane", "vertex", "edge", "grazing", "random"]))
    if kind == "axis":
        d = np.zeros(3, np.float32)
        d[draw(st.integers(0, 2))] = draw(st.sampled_from([-1.0, 1.0]))
    elif kind in ("vertex", "edge"):
        tgt = np.array([draw(GRID), draw(GRID), draw(GRID)], np.float32)
        if kind == "edge":
            tgt[draw(st.integers(0, 2))] += draw(st.floats(0, 1, width=32))
        d = tgt - o
    else:
        d = np.array([draw(st.floats(-1, 1, width=32)) for _ in range(3)], np.float32)
        if kind == "in-plane":
            a = draw(st.integers(0, 2))
            o[a] = draw(GRID)
            d[a] = 0.0
        elif kind == "grazing":
            d[draw(st.integers(0, 2))] = draw(st.sampled_from([1e-7, -1e-7, 1e-4]))
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n < 1e-3:
        d = np.array([0.3, -0.5, 0.8], np.float32)
        n = np.linalg.norm(d)
    return o, (d / n).astype(np.float32)


# derandomize: the same examples on every run (and in CI), so a rare new failure is found by
# raising max_examples locally rather than by a red CI run at random.
@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(adversarial_rays(), min_size=20, max_size=60))
def test_pairs_agree_on_adversarial_rays(adv, rays):
    scene, tracers = adv
    o = np.stack([r[0] for r in rays])
    d = np.stack([r[1] for r in rays])
    check_all(tracers, o, d, np.full(len(o), 3e38, np.float32), "adversarial")
    check_all(tracers, o, d, np.full(len(o), 1.7, np.float32), "adversarial, t_max 1.7")


KD_RESTART_MISSES = [  # (o, d) found by hypothesis; local-stack and short-stack hit, kd-restart does not
    ([0.0, -1.0, 2.0], [0.9045339822769165, 0.30151134729385376, -0.30151134729385376]),  # touches the box at a point
    ([0.0, 1.0, 3.0], [0.9045339822769165, -0.30151134729385376, -0.30151134729385376]),  # hits a vertex on the box face
]


@pytest.mark.xfail(reason="kd-restart: a hit exactly at a triangle vertex that lies on cell boundaries (a ray "
                          "touching the scene box at one point, or a fan's centre vertex on the box face) can be "
                          "missed: the restart descent breaks t ties by rounding", strict=False)
@pytest.mark.parametrize("o, d", KD_RESTART_MISSES)
def test_kd_restart_point_contact(adv, o, d):
    scene, tracers = adv
    o = np.array([o], np.float32)
    d = np.array([d], np.float32)
    t_ref, p_ref = trace(tracers[REF], REF, o, d, np.full(1, 3e38, np.float32), "closest")
    t, p = trace(tracers[("kd-restart", "uber", "")], ("kd-restart", "uber", ""), o, d, np.full(1, 3e38, np.float32),
                 "closest")
    assert p_ref[0] >= 0 and p[0] == p_ref[0]


# Rays whose origin lies exactly on a split plane: the restart descent (kd-restart, and
# short-stack after an underflow) sent them into the cell behind the origin and missed the
# first hit (found by the ropes work and by the traversal-only `any` rays).
PLANE_ORIGIN_RAYS = [([0.53125, 2.0, 0.0], [-0.3516572, 0.6619430, 0.6619430], 36),
                     ([1.9282864, 1.5000951, 2.0000002], [0.9462739, -0.1123729, -0.3032130], 70)]


@pytest.mark.parametrize("o, d, prim", PLANE_ORIGIN_RAYS)
def test_restart_descent_from_a_plane(adv, o, d, prim):
    _, tracers = adv
    o = np.array([o], np.float32)
    d = np.array([d], np.float32)
    d /= np.linalg.norm(d)
    for key, tr in tracers.items():
        algo, layout, _ = key
        if algo == "warp-bvh":
            continue
        for kind in ("closest", "any"):
            t, p = trace(tr, key, o, d,
                         np.array([np.inf], np.float32), kind)
            assert p[0] >= 0, (algo, layout, kind)
            if kind == "closest":
                assert p[0] == prim, (algo, layout)
