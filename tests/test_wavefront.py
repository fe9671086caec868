"""The wavefront layout (issue 34): the frame as camera rays, the lean closest-hit kernel, shading
that flags shadow rays, an order-keeping compaction, the any-hit kernel on exactly those rays and
a resolve. Its frames are the uber frames bit for bit, for every strategy that runs in it."""
import numpy as np
import pytest
import warp as wp

from engine.layouts import get_layout, valid_pairs
from engine.layouts.wavefront import compact_shadow
from engine.scene import load_scene
from engine.timing import StageTimer
from engine.tracer import Tracer

WAVEFRONT = [a for a, lay in valid_pairs() if lay == "wavefront"]
OFF = StageTimer("cpu", enabled=False)


@pytest.fixture(scope="module")
def scenes():
    return {name: load_scene(name, 24, 24) for name in ("cornell-box-point", "chairs-4")}


def test_every_strategy_runs_in_the_wavefront_layout():
    assert set(WAVEFRONT) == {"local-stack", "kd-restart", "short-stack", "ropes", "warp-bvh"}


@pytest.mark.parametrize("algo", WAVEFRONT)
@pytest.mark.parametrize("ray_type", ["primary", "primary+shadow"])
@pytest.mark.parametrize("name", ["cornell-box-point", "chairs-4"])
def test_frames_equal_the_uber_frames_bit_for_bit(scenes, algo, ray_type, name):
    tr = Tracer(scenes[name], algo, "cpu")
    a = get_layout("uber").frame(tr, ray_type, OFF)
    b = get_layout("wavefront").frame(tr, ray_type, StageTimer("cpu"))
    np.testing.assert_array_equal(b.t, a.t)
    np.testing.assert_array_equal(b.prim, a.prim)
    np.testing.assert_array_equal(b.colour, a.colour)
    assert b.rays == a.rays
    if ray_type == "primary+shadow":
        assert b.rays > b.t.size and (b.colour == 0).all(axis=-1).sum() > (a.prim < 0).sum()  # some shadowed


@pytest.mark.parametrize("params", [{"vector_loads": False}, {"work_fetch": "dynamic", "max_blocks": 2, "block_dim": 64},
                                    {"intersection": "woop"}])
def test_uber_parameters_apply_to_its_kernels(scenes, params):
    tr = Tracer(scenes["chairs-4"], "ropes", "cpu")
    a = get_layout("uber", params).frame(tr, "primary+shadow", OFF)
    b = get_layout("wavefront", params).frame(tr, "primary+shadow", OFF)
    np.testing.assert_array_equal(b.colour, a.colour)
    np.testing.assert_array_equal(b.prim, a.prim)


def test_compaction_keeps_the_pixel_order():
    """The queue holds exactly the flagged rays, in pixel order (a warp's rays stay neighbours)."""
    n = 37
    flag = np.zeros(n, np.int32)
    flag[[0, 3, 4, 10, 36]] = 1
    f = wp.array(flag, dtype=wp.int32, device="cpu")
    slot = wp.empty(n, dtype=wp.int32, device="cpu")
    wp.utils.array_scan(f, slot, inclusive=True)
    so = wp.array(np.arange(3 * n, dtype=np.float32).reshape(n, 3), dtype=wp.vec3, device="cpu")
    st = wp.array(np.arange(n, dtype=np.float32), dtype=wp.float32, device="cpu")
    qo, qd = wp.zeros(n, dtype=wp.vec3, device="cpu"), wp.zeros(n, dtype=wp.vec3, device="cpu")
    qt, pixel = wp.zeros(n, dtype=wp.float32, device="cpu"), wp.full(n, -1, dtype=wp.int32, device="cpu")
    wp.launch(compact_shadow, n, inputs=[f, slot, so, so, st, qo, qd, qt, pixel], device="cpu")
    assert list(pixel.numpy()[:5]) == [0, 3, 4, 10, 36] and (pixel.numpy()[5:] == -1).all()
    assert list(qt.numpy()[:5]) == [0, 3, 4, 10, 36]


def test_kernels_are_the_queue():
    tr = Tracer(load_scene("cornell-box-point", 8, 8), "local-stack", "cpu")
    names = [k.key for k in get_layout("wavefront").kernels(tr, "primary+shadow")]
    assert names[0] == "camera_rays" and names[2] == "shade_flag" and names[-1] == "resolve_shadow"
    assert len(names) == 6 and len(get_layout("wavefront").kernels(tr, "primary")) == 3
