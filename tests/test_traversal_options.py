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
    def make_walk(self, handle, stats, fetch_node=None):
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
    ref = trace(tr, {})
    got = trace(tr, {"vector_loads": True})
    np.testing.assert_array_equal(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    # float4 copies of the triangles, the first vertex's w carrying the triangle index
    v4 = tr.accel.ref_verts4.numpy()
    np.testing.assert_array_equal(v4[:, :3], tr.accel.ref_verts.numpy())
    np.testing.assert_array_equal(v4[0::3, 3].view(np.int32), tr.accel.leaf_tris.numpy())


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
        got = get_layout("uber", {"vector_loads": True, **DYNAMIC}).frame(tr, ray_type, timer)
        np.testing.assert_array_equal(got.prim, ref.prim)
        np.testing.assert_array_equal(got.colour, ref.colour)
        assert got.rays == ref.rays


@pytest.mark.parametrize("params, match", [
    ({"work_fetch": "dynamic"}, "needs max_blocks"),
    ({"max_blocks": 4, "work_fetch": "stealing"}, "work_fetch must be one of"),
    ({"vector_loads": "yes"}, "vector_loads must be true or false"),
])
def test_layout_options_checked(params, match):
    with pytest.raises(PhotonbenchError, match=match):
        get_layout("uber", params)


def test_speculative_checked():
    with pytest.raises(PhotonbenchError, match="speculative must be true or false"):
        get_strategy("local-stack", {"speculative": "maybe"})
    with pytest.raises(PhotonbenchError, match="unknown parameter"):
        get_strategy("short-stack", {"speculative": True})


def test_profile_spec_takes_the_options():
    from harness.profile import parse_spec
    algo, layout, sp, lp, kd = parse_spec("local-stack/uber:speculative=true,layout.vector_loads=true,"
                                          "layout.max_blocks=1056,layout.work_fetch=dynamic")
    assert (algo, layout, sp, kd) == ("local-stack", "uber", {"speculative": True}, {})
    assert lp == {"vector_loads": True, "max_blocks": 1056, "work_fetch": "dynamic"}
    get_strategy(algo, sp)
    get_layout(layout, lp)
