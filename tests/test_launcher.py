"""engine/launcher.py: a recorded launch does what wp.launch does with the same arguments."""
import numpy as np
import warp as wp

from engine.launcher import CACHED, Launcher


@wp.struct
class Offset:
    add: float


@wp.kernel
def axpb(a: float, x: wp.array(dtype=wp.float32), off: Offset, n: int, y: wp.array(dtype=wp.float32)):
    i = wp.tid()
    if i < n:
        y[i] = a * x[i] + off.add


def test_a_recorded_launch_takes_each_calls_arguments():
    dev = "cpu"
    x1 = wp.array(np.arange(8, dtype=np.float32), device=dev)
    x2 = wp.array(np.arange(8, dtype=np.float32) * 10, device=dev)
    y = wp.zeros(8, dtype=wp.float32, device=dev)
    off = Offset()
    off.add = 0.5
    launch = Launcher(dev)
    seen = []
    for a, x, n, dim, add in ((2.0, x1, 8, 8, 0.5), (3.0, x1, 8, 8, 0.5), (3.0, x2, 8, 8, 0.5), (3.0, x1, 4, 4, 0.5),
                              (3.0, x1, 8, 8, 1.5), (3, x1, 8, 8, 1.5)):
        off.add = add  # a struct's field assigned after its launch was recorded
        y.zero_()
        launch(axpb, dim, [a, x, off, n, y])
        seen.append(y.numpy().copy())
        expect = np.zeros(8, np.float32)
        expect[:n] = a * x.numpy()[:n] + add
        np.testing.assert_array_equal(seen[-1], expect)
    assert len(launch._cmds) == 2  # one recorded launch per set of arrays and structs (x1, x2)


def test_launcher_keeps_a_bounded_cache():
    dev = "cpu"
    y = wp.zeros(4, dtype=wp.float32, device=dev)
    off = Offset()
    launch = Launcher(dev)
    xs = [wp.full(4, float(k), dtype=wp.float32, device=dev) for k in range(CACHED + 8)]
    for k, x in enumerate(xs):
        launch(axpb, 4, [1.0, x, off, 4, y])
        assert y.numpy()[0] == k
    assert len(launch._cmds) == CACHED
    launch(axpb, 0, [1.0, xs[0], off, 4, y])  # an empty launch: nothing runs
    assert y.numpy()[0] == CACHED + 7
