"""Traversal-only ray types (`closest` / `any`), the Mitsuba peer on identical rays, the
ray orders and the depth-first node order (issue: traversal at the state of the art)."""
import numpy as np
import pytest

from engine.accel import KdParams, build_kdtree, depth_first_order, node_boxes
from engine.errors import PhotonbenchError
from engine.mitsuba_util import LLVM_HINT, best_variant
from engine.scene import load_scene
from engine.tracer import Tracer
from harness.bench import frames, photons, rays
from harness.bench import mitsuba as mitsuba_peer

SCENE = ("cornell-box-point", 24, 24)
VECTOR = best_variant(prefer_cuda=False) != "scalar_rgb"
needs_vector = pytest.mark.skipif(not VECTOR, reason=f"no vectorised Mitsuba variant here: {LLVM_HINT}")


@pytest.mark.parametrize("order", frames.RAY_ORDERS)
def test_ray_permutation_is_a_permutation(order):
    p = frames.ray_permutation(32, 16, order)
    assert sorted(p) == list(range(32 * 16))
    if order in ("tiles", "morton"):  # the first warp is the top-left 8x4 tile
        assert sorted(p[:32]) == sorted(y * 32 + x for y in range(4) for x in range(8))
    if order == "morton":  # and the first 256 rays the top-left 16x16 square
        assert sorted(p[:256]) == sorted(y * 32 + x for y in range(16) for x in range(16))
    with pytest.raises(PhotonbenchError):
        frames.ray_permutation(8, 8, "spiral")


def test_frame_rays_are_the_frames_rays():
    """closest = one camera ray per pixel; any = exactly the shadow rays the frame kernels cast
    (one per lit hit, t_max short of the light)."""
    fr = frames.frame_rays(SCENE, "cpu")
    o, d, tm = fr["rays"]["closest"]
    assert o.shape == d.shape == (24 * 24, 3) and np.isinf(tm).sum() == 0
    so, sd, st = fr["rays"]["any"]
    frame = frames.reference_frame(SCENE, "primary+shadow", "cpu")
    assert len(st) == frame.rays - 24 * 24 > 0
    np.testing.assert_allclose(np.linalg.norm(sd, axis=1), 1.0, rtol=1e-5)
    assert (st > 0).all()
    # the reference's any-hit answers are the frame's shadowing: a lit pixel is black iff occluded
    t, prim = fr["ref"]["any"]
    assert 0 < (prim >= 0).sum() < len(prim)


@pytest.mark.parametrize("strategy, layout", [("short-stack", "uber"), ("local-stack", "split"),
                                              ("kd-restart", "multipass"), ("warp-bvh", "uber")])
@pytest.mark.parametrize("ray_type", frames.TRAVERSAL_RAY_TYPES)
def test_traversal_ray_types_validate_and_time(strategy, layout, ray_type):
    row = rays.measure_rays(*SCENE, strategy=strategy, layout=layout, ray_type=ray_type, device="cpu",
                               repeats=2, warmup=0)
    fr = frames.frame_rays(SCENE, "cpu", (), "tiles")
    assert row["rays"] == len(fr["rays"][ray_type][0])
    assert row["mismatches"] == 0 and row["validated"]
    assert row["median_ms"] > 0 and row["mrays_per_s"] > 0
    assert "same rays" in row["validation"]
    # the timed kernels' registers, local memory and occupancy (from the CUDA driver: NaN here)
    assert all(np.isnan(row[k]) for k in ("registers", "local_bytes", "occupancy"))


def test_trace_kernels_are_the_launched_ones():
    """uber's trace launches exactly trace_kernels' kernel (one per ray kind and option), whose
    registers the rows report."""
    from engine.layouts import get_layout
    lay = get_layout("uber", {"intersection": "woop"})
    tr = frames.cached_tracer(SCENE, "ropes", (), "cpu")
    closest, = lay.trace_kernels(tr, "closest")
    assert closest is lay.trace_kernels(tr, "closest")[0] and closest is not lay.trace_kernels(tr, "any")[0]
    assert closest is not get_layout("uber").trace_kernels(tr, "closest")[0]
    assert lay.block_dim == 256 and get_layout("uber", {"block_dim": 64}).block_dim == 64


def test_any_needs_shadow_rays():
    with pytest.raises(PhotonbenchError, match="no point light"):
        rays.measure_rays("cornell-box", 16, 16, ray_type="any", device="cpu", repeats=1, warmup=0)


def test_wrong_hits_fail_validation(monkeypatch):
    """A strategy whose hits are wrong is refused, with the count, before anything is timed."""
    real = frames.compare_hits
    monkeypatch.setattr(frames, "compare_hits", lambda t, p, tr, pr: real(t * 1.01, p, tr, pr))
    with pytest.raises(PhotonbenchError, match=r"disagrees with local-stack/uber on 5[0-9][0-9] primary"):
        rays.measure_rays(*SCENE, strategy="short-stack", ray_type="closest", device="cpu", repeats=1, warmup=0)


def test_warp_bvh_peer_rule_and_failure(monkeypatch):
    """Warp's BVH is a peer with its own (non-watertight) triangle test: it is validated by the
    peer rule (cracks excused, at most PEER_MISMATCH_FRACTION of the rays may differ), and
    still fails on wrong hits; a failing peer is timed and shown as failing, not refused."""
    row = rays.measure_rays(*SCENE, strategy="warp-bvh", ray_type="closest", device="cpu", repeats=1, warmup=0)
    assert row["validated"] and row["validation"] == frames.PEER_VALIDATION
    real = frames.frame_rays.__wrapped__

    def wrong(*a):
        out = real(*a)
        t, p = out["ref"]["closest"]
        out["ref"]["closest"] = (t * 1.01, p)
        return out
    monkeypatch.setattr(frames, "frame_rays", wrong)
    bad = rays.measure_rays(*SCENE, strategy="warp-bvh", ray_type="closest", device="cpu", repeats=1, warmup=0)
    assert not bad["validated"] and bad["mismatches"] > frames.PEER_MISMATCH_FRACTION * bad["rays"]
    assert bad["median_ms"] > 0


@needs_vector
@pytest.mark.parametrize("ray_type", ["closest", "any", "primary+shadow"])
def test_mitsuba_peer_on_identical_rays(ray_type):
    row = mitsuba_peer.measure_mitsuba_rays(*SCENE, ray_type=ray_type, device="cpu", repeats=1, warmup=0)
    fr = frames.frame_rays(SCENE, "cpu", (), "tiles" if ray_type != "primary+shadow" else "rows")
    n_primary, n_shadow = len(fr["rays"]["closest"][0]), len(fr["rays"]["any"][0])
    want = {"closest": n_primary, "any": n_shadow, "primary+shadow": n_primary + n_shadow}[ray_type]
    assert row["rays"] == want and row["shadow_rays"] == (0 if ray_type == "closest" else n_shadow)
    assert row["validated"], row
    assert row["mismatches"] + row["shadow_mismatches"] == 0


@needs_vector
def test_mitsuba_peer_is_timed_by_its_kernels_below_its_wall_time():
    """Issue 30: the Mitsuba peer's median_ms is the GPU (here LLVM) time of its own kernels from
    Dr.Jit's kernel history, the host clock beside it; the kernels take less than the wall."""
    import drjit as dr
    row = mitsuba_peer.measure_mitsuba_rays("cornell-box", 128, 128, ray_type="closest", device="cpu",
                                       repeats=5, warmup=1)
    assert row["timing"] == "kernel-history" and row["kernels_timed"] >= 1
    assert 0 < row["median_ms"] < row["wall_median_ms"]
    assert row["min_ms"] <= row["median_ms"] and row["wall_min_ms"] <= row["wall_median_ms"]
    assert row["mrays_per_s"] == pytest.approx(row["rays"] / row["median_ms"] / 1e3)
    assert not dr.flag(dr.JitFlag.KernelHistory)   # restored


def test_our_rows_carry_kernel_and_wall_time():
    row = rays.measure_rays(*SCENE, ray_type="closest", device="cpu", repeats=3, warmup=0)
    assert row["timing"] == "host-clock"            # the CPU has no kernel timer
    assert 0 < row["median_ms"] <= row["wall_median_ms"] * (1 + 1e-9)
    assert {"wall_min_ms", "wall_p10_ms", "wall_p90_ms"} <= set(row)


@needs_vector
def test_mitsuba_peer_validation_can_fail(monkeypatch):
    """Shadow rays with the wrong t_max (the old bug: Ray3f's third argument is the time) are
    caught: Mitsuba then reports occluders beyond the light."""
    real = frames.frame_rays.__wrapped__

    def longer(*a):
        out = real(*a)
        so, sd, st = out["rays"]["any"]
        out["rays"]["any"] = (so, sd, st * 10.0)
        return out
    monkeypatch.setattr(frames, "frame_rays", longer)
    row = mitsuba_peer.measure_mitsuba_rays(*SCENE, ray_type="any", device="cpu", repeats=1, warmup=0)
    assert not row["validated"] and row["mismatches"] > 0


def test_mitsuba_peer_refuses_scalar(monkeypatch):
    import engine.mitsuba_util as mu
    monkeypatch.setattr(mu, "best_variant", lambda prefer_cuda=True: "scalar_rgb")
    with pytest.raises(PhotonbenchError, match="libllvm19"):
        mitsuba_peer.measure_mitsuba_rays(*SCENE, ray_type="closest", device="cpu", repeats=1, warmup=0)


def test_depth_first_order_is_the_same_tree():
    sc = load_scene("chairs-4", 16, 16)
    bfs = build_kdtree(sc.v0, sc.v1, sc.v2)
    dfs = depth_first_order(bfs)
    assert len(dfs.node_info) == len(bfs.node_info)
    (lo, hi, dep), (lo2, hi2, dep2) = node_boxes(bfs), node_boxes(dfs)
    leaf, leaf2 = (bfs.node_info & 3) == 3, (dfs.node_info & 3) == 3
    a, b = np.argsort(bfs.node_info[leaf] >> 2), np.argsort(dfs.node_info[leaf2] >> 2)
    np.testing.assert_array_equal(lo[leaf][a], lo2[leaf2][b])
    np.testing.assert_array_equal(hi[leaf][a], hi2[leaf2][b])
    np.testing.assert_array_equal(dep[leaf][a], dep2[leaf2][b])
    # children pairs adjacent and after their parent; the first child's subtree follows its pair
    inner = np.flatnonzero(leaf2 == 0)
    assert ((dfs.node_info[inner] >> 2) > inner).all()
    assert dfs.node_info[0] >> 2 == 1 and (dfs.node_info[1] & 3 == 3 or dfs.node_info[1] >> 2 == 3)


@pytest.mark.parametrize("strategy", ["local-stack", "short-stack", "kd-restart", "ropes"])
def test_depth_first_order_traces_the_same(strategy):
    sc = load_scene("chairs-4", 24, 24)
    a = Tracer(sc, strategy, "cpu").trace_primary()
    b = Tracer(sc, strategy, "cpu", kd_params=KdParams(node_order="dfs")).trace_primary()
    np.testing.assert_array_equal(a["prim"], b["prim"])
    np.testing.assert_array_equal(a["t"], b["t"])


def test_kd_params_reject_unknown_node_order():
    with pytest.raises(ValueError, match="node_order"):
        KdParams(node_order="random")


@needs_vector
def test_photon_rows_are_validated_and_can_fail():
    """A photon frame is checked against Mitsuba's path tracer (mean radiance); a frame with
    twice the energy fails."""
    row = photons.measure_photons("cornell-box", 32, 32, 4096, 1, device="cpu", repeats=1, warmup=0)
    assert row["validated"] and abs(row["validation_mean_ratio"] - 1) <= row["validation_tolerance"]
    ref, _ = photons.path_reference("cornell-box", 32, 32, 3)
    bad = photons.validate_photon_image(2.0 * ref, "cornell-box", 32, 32, 3, 4096)
    assert not bad["validated"] and bad["validation_mean_ratio"] == pytest.approx(2.0, rel=1e-6)


def test_preload_compiles_the_kernels_the_points_launch(monkeypatch):
    """bench's parallel preload collects, per device and block size, exactly the uber kernels
    the rays points will launch (and each strategy's instrumented walk); CPU points and other
    layouts are left to compile as they run."""
    import warp as wp

    import engine.tracer
    from engine.layouts import get_layout
    from engine.tracer import primary_kernel
    from engine.traversal import get_strategy
    assert rays.preload_kernels([{"strategy": "ropes", "ray_type": "closest", "device": "cpu"}]) == 0
    tr = frames.cached_tracer(SCENE, "ropes", (), "cpu")
    woop = get_layout("uber", {"intersection": "woop"})
    want = {id(k.module) for kind in ("closest", "any") for k in woop.trace_kernels(tr, kind)}
    want.add(id(primary_kernel(get_strategy("ropes").walk("closest", True)).module))
    calls = []
    monkeypatch.setattr(engine.tracer, "resolve_device", lambda d: "cuda:0")
    monkeypatch.setattr(wp, "force_load", lambda **kw: calls.append(kw))
    points = [{"strategy": "ropes", "ray_type": "closest", "layout_params": {"intersection": "woop"}},
              {"strategy": "ropes", "ray_type": "any", "layout_params": {"intersection": "woop"}},
              {"strategy": "short-stack", "ray_type": "primary+shadow", "layout_params": {"block_dim": 64}},
              {"strategy": "local-stack", "layout": "split", "ray_type": "closest"},
              {"strategy": "warp-bvh", "ray_type": "closest"}]
    assert rays.preload_kernels(points, workers=3) == 3 + 2
    by_block = {c["block_dim"]: {id(m) for m in c["modules"]} for c in calls}
    assert set(by_block) == {256, 64} and all(c["max_workers"] == 3 and c["device"] == "cuda:0" for c in calls)
    assert by_block[256] == want
    ss = get_strategy("short-stack")
    assert by_block[64] == {id(get_layout("uber", {"block_dim": 64}).kernels_for(ss, "primary+shadow")[0].module),
                            id(primary_kernel(ss.walk("closest", True)).module)}
