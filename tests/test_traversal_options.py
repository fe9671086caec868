"""The traversal options that change how a walk runs, not what it finds (vector loads,
dynamic work fetching, speculative descent): the same hits bit for bit, and what each
option does on its own. tests/test_strategies.py checks them against local-stack on the
built-in scenes and adversarial rays."""
import numpy as np
import pytest
import warp as wp

from engine.errors import PhotonbenchError
from engine.layouts import get_layout
from engine.scene import load_scene
from engine.timing import StageTimer
from engine.traversal import get_strategy
from engine.traversal.common import STAT_NAMES
from engine.traversal.local_stack import LocalStack, make_speculative_walk
from engine.tracer import Tracer
from harness.bench.frames import PEER_VALIDATION
from harness.bench.rays import measure_rays

DYNAMIC = {"max_blocks": 2, "block_dim": 64, "work_fetch": "dynamic"}


@pytest.fixture(scope="module")
def scene():
    return load_scene("chairs-4", 20, 20)


def trace(tracer, lp, kind="closest", stats=False, n=None):
    o, d = tracer.scene.camera.pixel_centre_rays()
    o, d = o[:n], d[:n]
    arr = lambda a, dt: wp.array(np.ascontiguousarray(a), dtype=dt, device="cpu")  # noqa: E731
    lay = get_layout("uber", lp)
    side = None
    if stats:
        from engine.traversal.common import make_side
        side = make_side(len(o), True, 0, "cpu")
    t, p = lay.trace(tracer, arr(o, wp.vec3), arr(d, wp.vec3), arr(np.full(len(o), 3e38, np.float32), wp.float32),
                     kind, StageTimer("cpu", enabled=False), stats, side)
    return t.numpy(), p.numpy(), (side.counters.numpy() if stats else None)


@wp.func
def always(pred: bool) -> bool:
    """A warp whose other lanes never stop looking: every lane speculates as far as it can."""
    return True


class SpeculateAlways(LocalStack):
    def make_walk(self, handle, stats, fetch_node=None, kind=""):
        from engine.traversal.common import fetch_node as scalar
        return make_speculative_walk(handle, stats, fetch_node or scalar, vote=always)


@pytest.mark.parametrize("kind", ["closest", "any"])
def test_speculation_visits_local_stacks_leaves(scene, kind):
    """With speculation at its furthest (each lane descends to a second leaf), the same hits and
    the same leaves and triangles intersected; only the descents (and the stack) grow."""
    ref = trace(Tracer(scene, "local-stack", "cpu"), {}, kind, stats=True)
    tr = Tracer(scene, "local-stack", "cpu")
    tr.strategy = SpeculateAlways(get_strategy("local-stack", {"speculative": True}).params)
    got = trace(tr, {}, kind, stats=True)
    np.testing.assert_array_equal(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    c, c_ref = got[2], ref[2]
    for s in ("leaves", "triangles"):
        np.testing.assert_array_equal(c[:, STAT_NAMES.index(s)], c_ref[:, STAT_NAMES.index(s)], err_msg=s)
    for s in ("nodes", "max_depth"):  # speculative descents push and visit more
        i = STAT_NAMES.index(s)
        assert (c[:, i] >= c_ref[:, i]).all() and c[:, i].sum() > c_ref[:, i].sum(), s


@pytest.mark.parametrize("algo", ["local-stack", "short-stack", "ropes"])
def test_vector_loads_bit_identical(scene, algo):
    tr = Tracer(scene, algo, "cpu")
    ref = trace(tr, {"vector_loads": False})
    got = trace(tr, {"vector_loads": True})
    np.testing.assert_array_equal(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    # float4 copies of the triangles, the first vertex's w carrying the triangle index
    v4 = tr.accel.ref_verts4.numpy()
    np.testing.assert_array_equal(v4[:, :3], tr.accel.ref_verts.numpy())
    np.testing.assert_array_equal(v4[0::3, 3].view(np.int32), tr.accel.leaf_tris.numpy())
    if algo == "ropes":  # and of the leaves' boxes
        np.testing.assert_array_equal(tr.accel.leaf_box4.numpy()[:, :3], tr.accel.leaf_box.numpy())


@pytest.mark.parametrize("algo", ["local-stack", "short-stack", "kd-restart", "ropes"])
@pytest.mark.parametrize("kind", ["closest", "any"])
def test_indexed_triangles_bit_identical(scene, algo, kind):
    """Triangles read through leaf_tris from one record per triangle find the same hits as the
    per-reference copies, with scalar and vector node loads, and test the same triangles."""
    tr = Tracer(scene, algo, "cpu")
    ref = trace(tr, {"vector_loads": False}, kind, stats=True)
    for loads in (False, True):
        got = trace(tr, {"vector_loads": loads, "triangles": "indexed"}, kind, stats=True)
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
        np.testing.assert_array_equal(got[2], ref[2])
    # one float4 record per triangle, its vertices in order
    v4 = tr.accel.tri_verts4.numpy().reshape(-1, 3, 4)
    assert len(v4) == len(scene.v0) < len(tr.accel.leaf_tris.numpy())
    for k, v in enumerate((scene.v0, scene.v1, scene.v2)):
        np.testing.assert_array_equal(v4[:, k, :3], np.asarray(v, np.float32))


@pytest.mark.parametrize("algo", ["local-stack", "short-stack", "kd-restart", "ropes"])
@pytest.mark.parametrize("kind", ["closest", "any"])
def test_leaf_refs_in_node_bit_identical(scene, algo, kind):
    """A leaf's reference range taken from its node: the same hits, leaves and triangle tests."""
    tr = Tracer(scene, algo, "cpu")
    ref = trace(tr, {"vector_loads": False}, kind, stats=True)
    for extra in ({"vector_loads": False}, {"vector_loads": True}, {"triangles": "indexed"}):
        got = trace(tr, {"leaf_refs": "node", **extra}, kind, stats=True)
        for g, r in zip(got, ref):
            np.testing.assert_array_equal(g, r)


def test_leaf_ranges_packed_in_the_leaf_nodes():
    """begin | count << 25 in a leaf node's second word; -1 where the count or begin is too big."""
    from engine.traversal.common import RANGE_BITS, pack_leaf_ranges
    info = np.array([(0 << 2) | 3, (2 << 2) | 0, (1 << 2) | 3, (2 << 2) | 3, (5 << 2) | 3])
    begin = np.array([0, 5, 5, 200, 0, (1 << RANGE_BITS) + 1, (1 << RANGE_BITS) + 2])  # leaf_begin (leaf 4 unused)
    got, is_leaf = pack_leaf_ranges(info, begin)
    assert is_leaf.tolist() == [True, False, True, True, True]
    # 5 refs at 0; none at 5; 195 refs do not fit in 7 bits; a first reference beyond 25 bits
    assert got.tolist() == [0 | 5 << RANGE_BITS, 5, -1, -1]
    tr = Tracer(load_scene("chairs-4", 8, 8), "local-stack", "cpu")
    nodes = tr.accel.nodes.numpy()
    leaf = (nodes[:, 0] & 3) == 3
    lb = tr.accel.leaf_begin.numpy()
    ids = nodes[leaf, 0] >> 2
    refs = nodes[leaf, 1]
    ok = refs != -1
    np.testing.assert_array_equal(refs[ok] & ((1 << RANGE_BITS) - 1), lb[ids[ok]])
    np.testing.assert_array_equal((refs[ok] >> RANGE_BITS) & 127, lb[ids[ok] + 1] - lb[ids[ok]])


def test_woop_records_map_the_triangle_to_the_unit_triangle():
    """Woop's record takes v0, v1, v2 to (1, 0, 0), (0, 1, 0), (0, 0, 0) in unit space (rows 1
    and 2 give u and v; row 0, its translation negated, the unit-space z, 0 in the plane); a
    degenerate triangle gets zeros."""
    from engine.traversal.common import woop_records
    rng = np.random.default_rng(3)
    v = rng.normal(size=(3, 50, 3)) * 10 + 100
    v[:, -1] = [[1, 2, 3], [2, 4, 6], [3, 6, 9]]  # collinear
    rec = woop_records(*v).astype(np.float64)
    assert rec.shape == (50, 3, 4) and rec.dtype == np.float64
    for k, (u, w) in enumerate(((1, 0), (0, 1), (0, 0))):
        p = np.concatenate([v[k, :-1], np.ones((49, 1))], 1)
        z = rec[:-1, 0, 3] - np.einsum("ij,ij->i", rec[:-1, 0, :3], p[:, :3])
        np.testing.assert_allclose(np.einsum("ij,ij->i", rec[:-1, 1], p), u, atol=1e-3)
        np.testing.assert_allclose(np.einsum("ij,ij->i", rec[:-1, 2], p), w, atol=1e-3)
        np.testing.assert_allclose(z, 0.0, atol=1e-3)
    assert not rec[-1].any()


@pytest.mark.parametrize("algo", ["local-stack", "short-stack", "kd-restart", "ropes"])
@pytest.mark.parametrize("kind", ["closest", "any"])
def test_woop_intersection_agrees_with_the_watertight_test(scene, algo, kind):
    """Woop's test finds the watertight test's hits (t within the peers' 1e-4, rays through
    edges excused as for the peers); its inline and indexed records, with the leaf range from
    the node or not, give the same answer bit for bit."""
    from harness.bench.agreement import hit_agreement
    tr = Tracer(scene, algo, "cpu")
    ref = trace(tr, {}, kind)
    got = trace(tr, {"intersection": "woop"}, kind)
    o, d = scene.camera.pixel_centre_rays()
    if kind == "closest":
        a = hit_agreement(scene, o, d, ref[0], got[0], rel=1e-4)
        assert a["disagree"] == 0, a
        same = np.isfinite(ref[0]) & np.isfinite(got[0])
        assert (got[1][same] == ref[1][same]).mean() > 0.99
    else:
        assert ((got[1] >= 0) != (ref[1] >= 0)).sum() <= 2
    assert (got[1] >= 0).sum() > len(o) // 4  # the scene is in view
    for extra in ({"triangles": "indexed"}, {"leaf_refs": "node"}, {"vector_loads": False, "triangles": "indexed"}):
        again = trace(tr, {"intersection": "woop", **extra}, kind)
        np.testing.assert_array_equal(again[0], got[0])
        np.testing.assert_array_equal(again[1], got[1])


def test_woop_rows_are_validated_by_the_peer_rule():
    """A kd-tree walk without the watertight test is validated like the peers and says so."""
    row = measure_rays("cornell-box-point", 24, 24, strategy="ropes", ray_type="closest", device="cpu",
                       repeats=1, warmup=0, layout_params={"intersection": "woop"})
    assert row["validated"] and row["validation"] == PEER_VALIDATION
    exact = measure_rays("cornell-box-point", 24, 24, strategy="ropes", ray_type="closest", device="cpu",
                         repeats=1, warmup=0)
    assert exact["validation"] != PEER_VALIDATION and get_layout("uber", {}).watertight
    assert not get_layout("uber", {"intersection": "woop"}).watertight
    frame = measure_rays("cornell-box-point", 24, 24, strategy="local-stack", ray_type="primary+shadow",
                         device="cpu", repeats=1, warmup=0, layout_params={"intersection": "woop"})
    assert frame["validated"] and frame["validation"] == PEER_VALIDATION and frame["rays"] > 24 * 24


def chain_tree(scene, depth: int):
    """A valid kd-tree `depth` levels deep: a chain of splits, each cutting an eighth off the
    current box on the next axis (a leaf) and going on into the rest, ending in one leaf. A
    leaf lists every triangle whose bounding box touches its closed box (a superset of those
    touching it, which the walks allow)."""
    from engine.accel.kdtree import LEAF, KdTree
    tris = np.stack([scene.v0, scene.v1, scene.v2], 1).astype(np.float32)
    t_lo, t_hi = tris.min(1), tris.max(1)
    lo, hi = t_lo.min(0), t_hi.max(0)
    cur_lo, cur_hi = lo.copy(), hi.copy()
    info, split, boxes = [], [], []
    for k in range(depth):
        a = k % 3
        s = np.float32(cur_lo[a] + (cur_hi[a] - cur_lo[a]) / 8)
        info += [((2 * k + 1) << 2) | a, (k << 2) | LEAF]
        split += [s, 0.0]
        b_hi = cur_hi.copy()
        b_hi[a] = s
        boxes.append((cur_lo.copy(), b_hi))
        cur_lo[a] = s
    info.append((depth << 2) | LEAF)
    split.append(0.0)
    boxes.append((cur_lo.copy(), cur_hi.copy()))
    lists = [np.flatnonzero(((t_lo <= b[1]) & (t_hi >= b[0])).all(1)) for b in boxes]
    return KdTree(node_split=np.array(split, np.float32), node_info=np.array(info, np.int32),
                  leaf_begin=np.concatenate([[0], np.cumsum([len(x) for x in lists])]).astype(np.int32),
                  leaf_tris=np.concatenate(lists).astype(np.int32),
                  leaf_bounds=np.array(boxes, np.float32), bounds=np.stack([lo, hi]).astype(np.float32),
                  stats={"max_depth": depth})


@pytest.mark.parametrize("layout", ["uber", "split", "multipass"])
def test_trees_deeper_than_the_stack(scene, layout, monkeypatch):
    """The walks without a full stack (ropes, short-stack, kd-restart) find on a 40-level tree
    exactly local-stack's hits on the default tree; local-stack refuses it in one line. The
    builder accepts max_depth up to 48 (the automatic depth stays within 32)."""
    import engine.tracer
    from engine.accel.kdtree import KdParams, structure_problems
    deep = chain_tree(scene, 40)
    assert structure_problems(deep, len(scene.v0), KdParams(max_depth=40)) == []
    ref = Tracer(scene, "local-stack", "cpu")
    monkeypatch.setattr(engine.tracer, "kdtree_for", lambda *a, **k: deep)
    o, d = scene.camera.pixel_centre_rays()
    arr = lambda a, dt: wp.array(np.ascontiguousarray(a), dtype=dt, device="cpu")  # noqa: E731
    rays = (arr(o, wp.vec3), arr(d, wp.vec3), arr(np.full(len(o), 3e38, np.float32), wp.float32))

    def run(tr, kind):
        t, p = get_layout(layout).trace(tr, *rays, kind, StageTimer("cpu", enabled=False))
        return t.numpy(), p.numpy()
    want = {kind: run(ref, kind) for kind in ("closest", "any")}
    for algo in ("ropes", "short-stack", "kd-restart"):
        if layout not in get_strategy(algo).layouts:
            continue
        tr = Tracer(scene, algo, "cpu")
        t, p = run(tr, "closest")
        np.testing.assert_array_equal(p, want["closest"][1], err_msg=algo)
        np.testing.assert_array_equal(t, want["closest"][0], err_msg=algo)
        np.testing.assert_array_equal(run(tr, "any")[1] >= 0, want["any"][1] >= 0, err_msg=algo)
    assert (want["closest"][1] >= 0).sum() > 100
    with pytest.raises(PhotonbenchError, match=r"local-stack: the kd-tree is 40 levels deep .* max_depth <= 32"):
        Tracer(scene, "local-stack", "cpu")


@pytest.mark.parametrize("n", [1, 31, 33, 400])
def test_dynamic_fetch_traces_every_ray_once(scene, n):
    tr = Tracer(scene, "local-stack", "cpu")
    ref = trace(tr, {}, n=n, stats=True)
    got = trace(tr, DYNAMIC, n=n, stats=True)
    np.testing.assert_array_equal(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    np.testing.assert_array_equal(got[2], ref[2])
    assert get_layout("uber", DYNAMIC).params.launch_dim(n) == min(128, -(-n // 32) * 32)


@pytest.mark.parametrize("ray_type", ["primary", "primary+shadow"])
def test_frame_with_every_option(ray_type):
    sc = load_scene("cornell-box-point", 16, 16)
    for algo, sp in (("local-stack", {}), ("local-stack", {"speculative": True}), ("short-stack", {})):
        tr = Tracer(sc, algo, "cpu", sp)
        timer = StageTimer("cpu", enabled=False)
        ref = get_layout("uber").frame(tr, ray_type, timer)
        for extra in ({}, {"triangles": "indexed"}):
            got = get_layout("uber", {"vector_loads": True, **DYNAMIC, **extra}).frame(tr, ray_type, timer)
            np.testing.assert_array_equal(got.prim, ref.prim)
            np.testing.assert_array_equal(got.colour, ref.colour)
            assert got.rays == ref.rays


@pytest.mark.parametrize("params, match", [
    ({"work_fetch": "dynamic"}, "needs max_blocks"),
    ({"max_blocks": 4, "work_fetch": "stealing"}, "work_fetch must be one of"),
    ({"vector_loads": "maybe"}, "vector_loads must be true or false"),
    ({"triangles": "packed"}, "triangles must be one of inline, indexed"),
    ({"leaf_refs": "tree"}, "leaf_refs must be one of array, node"),
    ({"intersection": "moller"}, "intersection must be one of watertight, woop"),
])
def test_layout_options_checked(params, match):
    with pytest.raises(PhotonbenchError, match=match):
        get_layout("uber", params)


def test_ropes_prefetch_checked():
    assert get_strategy("ropes", {"prefetch": True}).params.prefetch
    with pytest.raises(PhotonbenchError, match="prefetch must be true or false"):
        get_strategy("ropes", {"prefetch": "soon"})


def test_speculative_checked():
    with pytest.raises(PhotonbenchError, match="speculative must be true or false"):
        get_strategy("local-stack", {"speculative": "maybe"})
    with pytest.raises(PhotonbenchError, match="unknown parameter"):
        get_strategy("short-stack", {"speculative": True})


def test_shared_stack_checked():
    """An entry count from a TOML integer or the command line's word for one, in 0..16 (16 entries
    of 256 threads take 32 KiB of a block's 48 KiB of static shared memory; 24 do not fit beside
    Warp's own use); anything else is a one-line error."""
    assert get_strategy("local-stack", {"shared_stack": "8"}).params.shared_stack == 8
    assert get_strategy("local-stack", {"shared_stack": 16, "speculative": True}).params.shared_stack == 16
    assert get_strategy("local-stack").params.shared_stack == 0
    for bad in (17, -1, "x", True, 2.5, "1.5"):
        with pytest.raises(PhotonbenchError, match=r"shared_stack must be an entry count in 0\.\.16"):
            get_strategy("local-stack", {"shared_stack": bad})


def test_offline_registers_without_a_gpu(capsys):
    """harness.bench.profile --offline-arch compiles the trace kernels for sm_90 here and reads their
    registers, local and static shared memory from the cubin: local-stack's 32-entry stack is
    256 bytes of local memory, ropes needs none; shared_stack=8 adds 8 entries x 256 threads x
    8 bytes of shared memory to local-stack's kernel."""
    import re
    from harness.bench.profile import main
    assert main(["cornell-box", "local-stack", "ropes", "local-stack:shared_stack=8", "--width", "8", "--height", "8",
                 "--ray-types", "closest", "--offline-arch", "90"]) == 0
    row = re.compile(r"^(\S+) .* sm_90\s+(\d+) registers\s+(\d+) B local\s+(\d+) B shared$")
    got = {m[1]: tuple(map(int, m.groups()[1:])) for m in map(row.match, capsys.readouterr().out.splitlines()) if m}
    assert set(got) == {"local-stack", "ropes", "local-stack:shared_stack=8"}
    assert got["local-stack"][1] == 256 and got["ropes"][1] == 0
    assert all(16 <= regs <= 255 for regs, _, _ in got.values())
    assert got["local-stack:shared_stack=8"][2] - got["local-stack"][2] == 8 * 256 * 8


def test_offline_registers_of_a_module_with_several_kernels(capsys):
    """The split layout's shading kernel shares its module with others: each kernel's entry point
    is found by its name in the cubin, and every kernel of the layout gets its line."""
    from harness.bench.profile import main
    assert main(["cornell-box", "local-stack/split", "--width", "8", "--height", "8", "--ray-types", "closest",
                 "--offline-arch", "90"]) == 0
    kernels = [ln.split()[2] for ln in capsys.readouterr().out.splitlines() if "sm_90" in ln]
    assert len(kernels) == 3 and "shade_primary" in kernels
    assert any(k.startswith("traverse_kernel") for k in kernels)


def test_profile_spec_takes_the_options():
    from harness.bench.profile import parse_spec
    algo, layout, sp, lp, kd = parse_spec("local-stack/uber:speculative=true,layout.vector_loads=true,"
                                          "layout.max_blocks=1056,layout.work_fetch=dynamic")
    assert (algo, layout, sp, kd) == ("local-stack", "uber", {"speculative": True}, {})
    assert lp == {"vector_loads": True, "max_blocks": 1056, "work_fetch": "dynamic"}
    get_strategy(algo, sp)
    get_layout(layout, lp)


def test_vector_loads_default_follows_the_strategy():
    """Unset, `vector_loads` is the strategy's default: on for local-stack, kd-restart and ropes
    (faster on the H100), off for short-stack (slower there); set, it wins for every strategy."""
    from engine.layouts.uber import UberParams
    from engine.traversal import get_strategy
    unset, on, off = UberParams.from_params({}), UberParams.from_params({"vector_loads": True}), \
        UberParams.from_params({"vector_loads": False})
    assert unset.vector_loads is None
    for name, default in (("local-stack", True), ("kd-restart", True), ("ropes", True), ("short-stack", False)):
        s = get_strategy(name)
        assert unset.loads(s) is default and on.loads(s) is True and off.loads(s) is False, name
    with pytest.raises(ValueError, match="vector_loads must be true or false"):
        UberParams.from_params({"vector_loads": "maybe"})
