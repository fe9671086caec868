"""Pass images into one image: the float64 sum on the device and the host's sum in pass order,
shared by the photon mapper's runner and the bidirectional one (engine/photon/vcm)."""
from __future__ import annotations

import numpy as np
import warp as wp

# Per-stage seconds of a pass runner's stats; eye_s includes an estimator's shadow and gather rays.
STAGES = ("eye_s", "emit_s", "trace_s", "index_s", "gather_s")


def sum_in_pass_order(images: dict, passes: int, shape) -> np.ndarray:
    """The mean of the pass images {k: (H, W, 3)}, summed in float64 in pass order: the same
    image whichever device or worker rendered a pass."""
    acc = np.zeros(shape, np.float64)
    for k in range(passes):
        acc += np.asarray(images[k]).reshape(shape)
    return (acc if passes == 1 else acc / passes).astype(np.float32)


@wp.kernel
def accumulate_image(img: wp.array(dtype=wp.vec3), acc: wp.array(dtype=wp.vec3d), first: int):
    i = wp.tid()
    c = img[i]
    v = wp.vec3d(wp.float64(c[0]), wp.float64(c[1]), wp.float64(c[2]))
    if first == 0:
        v = acc[i] + v
    acc[i] = v


@wp.kernel
def mean_image(acc: wp.array(dtype=wp.vec3d), passes: wp.float64, img: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    m = acc[i] / passes
    img[i] = wp.vec3(wp.float32(m[0]), wp.float32(m[1]), wp.float32(m[2]))


class PassSum:
    """acc (+)= img in float64 on the device, then the mean: the host's pass-order sum, bit for bit.
    Mixed into a pass runner that has `img`, `pixels`, `device` and `launch`."""
    acc = None

    def add_to_sum(self, first: bool):
        if self.acc is None:
            self.acc = wp.empty(self.pixels, dtype=wp.vec3d, device=self.device)
        self.launch(accumulate_image, self.pixels, [self.img, self.acc, int(first)])

    def mean_of_sum(self, passes: int) -> wp.array:
        self.launch(mean_image, self.pixels, [self.acc, float(passes), self.img])
        return self.img
