"""Fixed-radius gathering (paper section 4): direct visualisation of the photon map.

After each photon generation every visible point (engine/photon/eye.py) sums the power of
the photons within the gather radius r that arrived on its side of the surface, times
f / (pi r^2). No final gather, no filtering. The photon test is shared by every index
(engine/photon/index): both accept exactly the same photons, so they give the same image up
to the order of the float sums.
"""
from __future__ import annotations

import warp as wp

GATHER_FIELDS = ("pos", "dir", "power")  # what the gathers read of a photon


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    const float4 v = __ldg(reinterpret_cast<const float4*>(a.data) + i);
    return wp::vec4(v.x, v.y, v.z, v.w);
#else
    return a.data[i];
#endif
""")
def load_vec4(a: wp.array(dtype=wp.vec4), i: int) -> wp.vec4:
    """a[i] in one 16-byte load on the GPU (Warp's vec4 is only 4-byte aligned, so a plain
    a[i] becomes four loads): the gather's inner loop reads a photon's position and path
    length this way. The arrays are contiguous and 16-byte aligned (wp.empty)."""
    ...


@wp.func
def gathered_power(x: wp.vec3, n: wp.vec3, max_seg: int, r2: float, ph_pos: wp.array(dtype=wp.vec4),
                   ph_dir: wp.array(dtype=wp.vec3), ph_power: wp.array(dtype=wp.vec3), j: int) -> wp.vec3:
    """Photon j's power if it counts for the visible point (x, n): within r, its path short
    enough for this eye path (both from one load of pos, segments), arrived on n's side.
    Direction and power are read only for photons inside the radius (most of a box is not)."""
    q = load_vec4(ph_pos, j)
    dx = wp.vec3(q[0] - x[0], q[1] - x[1], q[2] - x[2])
    if wp.dot(dx, dx) <= r2 and q[3] <= float(max_seg):
        if wp.dot(ph_dir[j], n) < 0.0:
            return ph_power[j]
    return wp.vec3(0.0)
