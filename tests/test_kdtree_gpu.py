"""The Warp kd-tree builder (engine/accel/kdtree_gpu.py, issue 13): its trees pass the numpy
builder's invariant checks (tests/test_kdtree.py), are that builder's trees on Warp's CPU
device, cost at most 5% more SAH, and every traversal strategy and layout on them agrees hit
for hit with local-stack on the numpy builder's tree (tests/test_strategies.py)."""
import numpy as np
import pytest
from conftest import devices
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_kdtree import adversarial_scenes, check_rays, check_tree, node_boxes, random_soup
from test_strategies import KD_PAIRS, adversarial_rays, adversarial_scene, check_all, check_scene

from engine.accel import KD_BUILDERS, KdParams, build_kdtree, build_kdtree_gpu, build_tree, kdtree_gpu, sah_cost
from engine.accel.kdtree import LEAF
from engine.errors import PhotonbenchError, UnknownNameError
from engine.scene import load_scene
from engine.tracer import Tracer, kdtree_for

ARRAYS = ("node_info", "node_split", "leaf_begin", "leaf_bounds", "bounds")
SAH_TOLERANCE = 1.05        # the target: within 5% of the numpy builder's SAH cost
GPU = KdParams(builder="gpu")


def gpu_tree(T, params=None, device="cpu"):
    return build_kdtree_gpu(T[:, 0], T[:, 1], T[:, 2], params, device=device)


def cpu_tree(T, params=None):
    return build_kdtree(T[:, 0], T[:, 1], T[:, 2], params)


def assert_same_tree(a, b):
    """Node for node, plane for plane, box for box; each leaf the same set of triangles (the
    order inside a leaf is the builders' own)."""
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    lb = a.leaf_begin
    for leaf in range(len(lb) - 1):
        assert np.array_equal(np.sort(a.leaf_tris[lb[leaf]:lb[leaf + 1]]),
                              np.sort(b.leaf_tris[lb[leaf]:lb[leaf + 1]])), f"leaf {leaf}"


def check_against_cpu(T, params, device, tight=True):
    """The gpu builder's tree on `device`: every invariant, and on Warp's CPU device the numpy
    builder's tree itself (the same float64 operations); elsewhere at most 5% more SAH."""
    p = params or KdParams()
    b = gpu_tree(T, p, device)
    check_tree(b, T, p, tight_tol=1e-6 if tight and p.perfect_splits else None)
    a = cpu_tree(T, p)
    if device == "cpu":
        assert_same_tree(a, b)
    assert b.stats["sah_cost"] <= SAH_TOLERANCE * a.stats["sah_cost"] + 1e-12
    assert b.stats["builder"] == "gpu" and b.stats["params"]["builder"] == "gpu"
    return b


# ----------------------------------------------------------------------------- registry, parameters

def test_registry_and_params():
    assert set(KD_BUILDERS) == {"cpu", "gpu"}
    assert KD_BUILDERS["gpu"] is build_kdtree_gpu and KD_BUILDERS["cpu"] is build_kdtree
    assert KdParams().builder == "auto" and KdParams.from_params({"builder": "gpu"}) == GPU
    assert KdParams().resolved_builder("cpu") == "cpu" and KdParams().resolved_builder("cuda:0") == "gpu"
    assert KdParams(builder="cpu").resolved_builder("cuda:0") == "cpu" and GPU.resolved_builder("cpu") == "gpu"
    with pytest.raises(UnknownNameError, match=r'"warp": kd-tree builder unknown \(known: auto, cpu, gpu\)'):
        KdParams(builder="warp")
    with pytest.raises(UnknownNameError):
        KdParams(builder=1)
    assert repr(GPU) != repr(KdParams(builder="cpu"))      # tree caches key on repr(params)


def test_cache_files_are_per_builder(tmp_path, monkeypatch):
    monkeypatch.setenv("PHOTONBENCH_CACHE", str(tmp_path))
    scene = load_scene("cornell-box", 8, 8)
    a = kdtree_for(scene, KdParams(builder="cpu"), device="cpu")
    b = kdtree_for(scene, GPU, device="cpu")
    assert (a.stats["builder"], b.stats["builder"]) == ("cpu", "gpu")
    assert not a.stats["cached"] and not b.stats["cached"]
    assert len(list(tmp_path.glob("kdtree-*.npz"))) == 2
    assert kdtree_for(scene, KdParams(), device="cpu").stats["builder"] == "cpu"    # auto on the CPU: cpu's file
    again = kdtree_for(scene, GPU, device="cpu")
    assert again.stats["cached"] and again.stats["builder"] == "gpu"
    assert len(list(tmp_path.glob("kdtree-*.npz"))) == 2
    assert_same_tree(a, b)


# ----------------------------------------------------------------------------- trees

@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_soup(seed, device):
    rng = np.random.default_rng(seed)
    T = random_soup(rng, 300, size=[0.02, 0.1, 0.3][seed])
    tree = check_against_cpu(T, None, device)
    check_rays(tree, T, rng, num_rays=60)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("params", [KdParams(perfect_splits=False), KdParams(max_depth=3), KdParams(min_leaf_size=50),
                                    KdParams(intersection_cost=1e-3), KdParams(empty_bonus=0.0, min_leaf_size=0),
                                    KdParams(node_order="dfs")],
                         ids=["no-perfect-splits", "max-depth-3", "min-leaf-50", "tiny-c_i", "no-bonus-min-leaf-0", "dfs"])
def test_parameters(params, device):
    T = random_soup(np.random.default_rng(3), 400, size=0.05)
    tree = check_against_cpu(T, params, device)
    if params.max_depth:
        assert tree.stats["max_depth"] <= params.max_depth
    if params.intersection_cost < 1:
        assert tree.stats["num_nodes"] == 1


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(adversarial_scenes())
def test_adversarial_scenes(scene):
    T, p, seed = scene
    tree = check_against_cpu(T, p, "cpu")
    if len(T):
        check_rays(tree, T, np.random.default_rng(seed), num_rays=10)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("name", ["cornell-box", "cornell-glass", "cornell-chair", "chairs-4"])
def test_builtin_scenes_sah(name, device):
    """SAH cost within 5% of the numpy builder's (the same tree on the CPU device), the same
    statistics, and the structural checks (node links, boxes from the planes, leaf boxes)."""
    scene = load_scene(name, 8, 8)
    a = build_kdtree(scene.v0, scene.v1, scene.v2)
    b = build_kdtree_gpu(scene.v0, scene.v1, scene.v2, device=device)
    assert b.stats["sah_cost"] <= SAH_TOLERANCE * a.stats["sah_cost"]
    assert np.isclose(sah_cost(b), b.stats["sah_cost"], rtol=1e-12) and np.isclose(sah_cost(a), a.stats["sah_cost"])
    lo, hi, depth = node_boxes(b)
    leaf = (b.node_info & 3) == LEAF
    assert (b.leaf_bounds[b.node_info[leaf] >> 2, 0] == lo[leaf]).all() and depth.max() <= 32
    if device == "cpu":
        assert_same_tree(a, b)
        for k in ("num_nodes", "num_leaves", "empty_leaves", "max_depth", "refs", "triangles", "max_depth_limit"):
            assert a.stats[k] == b.stats[k], k
    if name == "cornell-box":                   # small enough for the closed-box check of every (leaf, triangle)
        check_tree(b, np.stack([scene.v0, scene.v1, scene.v2], axis=1), tight_tol=1e-6)


# ----------------------------------------------------------------------------- degenerate input

def _tri(*pts):
    return np.array([pts], np.float32)


@pytest.mark.parametrize("device", devices())
def test_degenerate_inputs(device):
    rng = np.random.default_rng(8)
    one = _tri([0, 0, 0], [1, 0, 0], [0, 1, 0])
    coplanar = random_soup(rng, 200, size=0.05)
    coplanar[:, :, 2] = np.float32(0.5)                 # every triangle in one plane: a flat root box
    copies = np.repeat(_tri([0.1, 0.2, 0.3], [0.9, 0.25, 0.3], [0.4, 0.8, 0.7]), 3000, axis=0)
    # a layer of triangles lying exactly in the plane the SAH cuts, between two blocks of clutter
    blob = random_soup(rng, 120, size=0.02) * np.float32(0.4)
    layer = random_soup(rng, 80, size=0.05)
    layer[:, :, 1] = np.float32(0.5)
    in_plane = np.concatenate([blob, layer, blob + np.float32([0.3, 0.6, 0.3])])
    for T in (one, coplanar, copies, in_plane):
        tree = check_against_cpu(T, None, device, tight=len(T) < 1000)
        check_rays(tree, T, rng, num_rays=20)
    tree = gpu_tree(one, device=device)
    assert tree.node_info.tolist() == [LEAF] and tree.leaf_tris.tolist() == [0]
    assert gpu_tree(copies, device=device).stats["num_leaves"] == 1     # nothing to separate: one leaf
    planes = gpu_tree(in_plane, device=device)
    inner = (planes.node_info & 3) == 1
    assert np.isin(planes.node_split[inner], np.float32([np.nextafter(np.float32(0.5), np.float32(0)), 0.5,
                                                        np.nextafter(np.float32(0.5), np.float32(1))])).any(), \
        "the layer's plane is a split"
    z = np.zeros((0, 3), np.float32)
    empty = build_kdtree_gpu(z, z, z, device=device)
    assert empty.node_info.tolist() == [LEAF] and empty.leaf_begin.tolist() == [0, 0]
    assert empty.stats["triangles"] == 0


def test_bad_input_is_one_line(monkeypatch):
    v = np.zeros((2, 3), np.float32)
    bad = v.copy()
    bad[0, 0] = np.nan
    for args in ((bad, v, v), (v, v, np.zeros((3, 3), np.float32))):
        with pytest.raises(ValueError) as e:
            build_kdtree_gpu(*args, device="cpu")
        assert "\n" not in str(e.value)
    # references beyond what the builder indexes: a clear error, not a crash
    T = random_soup(np.random.default_rng(1), 300, size=0.3)
    monkeypatch.setattr(kdtree_gpu, "MAX_REFS", 400)
    with pytest.raises(PhotonbenchError, match="references at depth") as e:
        gpu_tree(T)
    assert "\n" not in str(e.value)


def test_build_tree_dispatches_on_the_device():
    T = random_soup(np.random.default_rng(2), 50)
    assert build_tree(T[:, 0], T[:, 1], T[:, 2], device="cpu").stats["builder"] == "cpu"
    assert build_tree(T[:, 0], T[:, 1], T[:, 2], GPU, device="cpu").stats["builder"] == "gpu"


# ----------------------------------------------------------------------------- traversal on its trees

GPU_PAIRS = [("local-stack", "uber")] + KD_PAIRS     # every kd-tree algorithm x layout


def _gpu_tracers(scene):
    from test_strategies import STRATEGY_PARAMS
    return {pair: Tracer(scene, pair[0], "cpu", STRATEGY_PARAMS.get(pair[0]), kd_params=GPU) for pair in GPU_PAIRS}


def _reference(scene):
    return Tracer(scene, "local-stack", "cpu", kd_params=KdParams(builder="cpu"))


@pytest.mark.parametrize("name", ["cornell-box", "cornell-glass", "chairs-4"])
def test_strategies_agree_on_builtin_scenes(name):
    """Every algorithm x layout on the gpu builder's tree against local-stack/uber on the cpu
    builder's: 100% of the primary and shadow rays."""
    scene = load_scene(name, 40, 40)
    tracers = _gpu_tracers(scene)
    assert all(t.tree.stats["builder"] == "gpu" for t in tracers.values())
    check_scene(scene, tracers, GPU_PAIRS, _reference(scene))


@pytest.fixture(scope="module")
def adv_gpu():
    s = adversarial_scene()
    return _gpu_tracers(s), _reference(s)


@settings(max_examples=15, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(adversarial_rays(), min_size=20, max_size=60))
def test_strategies_agree_on_adversarial_rays(adv_gpu, rays):
    tracers, reference = adv_gpu
    o = np.stack([r[0] for r in rays])
    d = np.stack([r[1] for r in rays])
    check_all(tracers, o, d, np.full(len(o), 3e38, np.float32), "adversarial, gpu-built tree", GPU_PAIRS, reference)
    check_all(tracers, o, d, np.full(len(o), 1.7, np.float32), "adversarial, gpu-built tree, t_max 1.7", GPU_PAIRS,
              reference)


def test_build_rows_validate_and_can_skip_the_cpu_comparison():
    """The build measure: a kd-gpu row is checked against the cpu builder's tree (SAH ratio,
    same tree); with compare_cpu false (chairs-4096 in experiments/build.toml) by its structure
    alone, and the validation text says so."""
    from harness.bench.build import measure_build
    row = measure_build("cornell-box", "kd-gpu", device="cpu", repeats=1, warmup=0)
    assert row["validated"] and row["sah_vs_cpu"] == pytest.approx(1.0) and row["same_tree_as_cpu"]
    alone = measure_build("cornell-box", "kd-gpu", device="cpu", repeats=1, warmup=0, compare_cpu=False)
    assert alone["validated"] and "sah_vs_cpu" not in alone and "compare_cpu = false" in alone["validation"]


def test_mitsuba_build_row_is_validated_and_can_fail(monkeypatch):
    """The build measure's `mitsuba` builder times Mitsuba's scene construction over the same
    triangles and checks the built scene's hits against the reference strategy; a scene built
    from moved triangles fails that check."""
    from harness.bench import build
    row = build.measure_build("chairs-4", "mitsuba", device="cpu", repeats=1, warmup=0)
    assert row["validated"] and row["mismatches"] == 0 and row["rays"] == build.MITSUBA_BUILD_RAYS ** 2
    assert row["build_ms"] > 0 and row["variant"] and row["structure"]

    real = build.mitsuba_build

    def moved(sc, device):
        import dataclasses
        shift = np.float32([0.0, 0.05, 0.0])
        return real(dataclasses.replace(sc, v0=sc.v0 + shift, v1=sc.v1 + shift, v2=sc.v2 + shift), device)
    monkeypatch.setattr(build, "mitsuba_build", moved)
    bad = build.measure_build("chairs-4", "mitsuba", device="cpu", repeats=1, warmup=0)
    assert not bad["validated"] and bad["mismatches"] > 0


@pytest.mark.parametrize("builder", ["bvh-sah", "bvh-median"])
def test_warp_bvh_build_row_is_validated_and_can_fail(builder, monkeypatch):
    """Issue 30: Warp's BVH build rows are checked like Mitsuba's, by the built BVH's closest hits
    on a small frame against the reference strategy; wrong reference answers fail the row."""
    from harness.bench import build, frames
    row = build.measure_build("chairs-4", builder, device="cpu", repeats=1, warmup=0)
    assert row["validated"] and row["mismatches"] == 0 and row["rays"] == build.MITSUBA_BUILD_RAYS ** 2
    assert row["timed_from"] == "device arrays" and "mesh_query_ray" in row["validation"]
    real = frames.frame_rays.__wrapped__

    def wrong(*a):
        out = real(*a)
        t, p = out["ref"]["closest"]
        out["ref"]["closest"] = (t * 1.01, p)
        return out
    monkeypatch.setattr(frames, "frame_rays", wrong)
    bad = build.measure_build("chairs-4", builder, device="cpu", repeats=1, warmup=0)
    assert not bad["validated"] and bad["mismatches"] > 0


def test_kd_build_rows_say_the_upload_is_timed():
    from harness.bench import build
    row = build.measure_build("cornell-box", "kd-gpu", device="cpu", repeats=1, warmup=0, compare_cpu=False)
    assert row["timed_from"].startswith("host arrays")
