"""Gathering (paper section 4): radiance estimates at gather points from the photon maps.

After each photon generation every gather point (the visible points of engine/photon/eye.py,
or an estimator's own points: final-gather hits, SPPM's per-pixel points) sums the power of
the photons of one map within its radius r that arrived on its side of the surface and whose
path is short enough for the point's eye path. Two kinds of gather, both in every index
(engine/photon/index):
  fixed radius  acc += weight * sum(power) / (pi r^2): the density estimate, one r per pass
                (direct visualisation, the paper's; nee; final gather)
  counted       per-point radius; count += M and flux += weight * sum(power), for the
                statistics of stochastic progressive photon mapping (estimators/sppm.py)
The photon test (`photon_counts`) is shared by every index: they accept exactly the same
photons, so they give the same image up to the order of the float sums.
"""
from __future__ import annotations

import functools

import warp as wp

from ..materials import ALL_KINDS, BsdfTable, has_transmission
from .bsdf import PointSurface, photon_bsdf_func

GATHER_FIELDS = ("pos", "dir", "power")  # what the gathers read of a photon
# A gather point on a non-Lambertian BSDF (a rough conductor, plastic, ...) weighs every photon
# by f(eye, photon) (photon_gathered); Lambertian points keep albedo / pi in their weight.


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
def photon_counts(x: wp.vec3, n: wp.vec3, max_seg: int, r2: float, ph_pos: wp.array(dtype=wp.vec4),
                  ph_dir: wp.array(dtype=wp.vec3), j: int, sided: int) -> int:
    """1 if photon j counts for the gather point (x, n): within r, its path short enough for
    this eye path (both from one load of pos, segments), arrived on n's side (sided 0: either
    side, a BSDF that transmits). The direction is read only for photons inside the radius
    (most of a box is not)."""
    q = load_vec4(ph_pos, j)
    dx = wp.vec3(q[0] - x[0], q[1] - x[1], q[2] - x[2])
    if wp.dot(dx, dx) <= r2 and q[3] <= float(max_seg):
        if sided == 0 or wp.dot(ph_dir[j], n) < 0.0:
            return 1
    return 0


@wp.func
def point_sided(tab: BsdfTable, wo: wp.vec4) -> int:
    """0 where the gather point's BSDF transmits (photons from both sides count: rough glass,
    principled with spec_trans, a blend with a dielectric), else 1."""
    mat = int(wo[3])
    if mat >= 0:
        if has_transmission(tab, mat):
            return 0
    return 1


@functools.cache
def photon_gathered_func(kinds: tuple = ALL_KINDS):
    """photon_gathered with the BSDF dispatch of the given kinds only (the gathers' variant for a
    scene's kinds: engine/photon/bsdf.non_lambertian)."""
    photon_bsdf = photon_bsdf_func(kinds)

    @wp.func
    def photon_gathered(tab: BsdfTable, n: wp.vec3, wo: wp.vec4, ps: PointSurface, ph_dir: wp.array(dtype=wp.vec3),
                        ph_power: wp.array(dtype=wp.vec3), j: int) -> wp.vec3:
        """What photon j (that counts) brings the gather point: its power, times the point's BSDF
        for its direction where the point is not Lambertian (wo: the eye direction and, in w, the
        material; -1: Lambertian, the point's weight holds albedo / pi; ps: the point's texture
        coordinates and tangent, point_surface)."""
        mat = int(wo[3])
        if mat < 0:
            return ph_power[j]
        return wp.cw_mul(photon_bsdf(tab, mat, ps, n, wp.vec3(wo[0], wo[1], wo[2]), ph_dir[j]), ph_power[j])

    return photon_gathered


photon_gathered = photon_gathered_func(ALL_KINDS)  # every kind


@wp.func
def point_surface(vp_surf: wp.array(dtype=PointSurface), i: int) -> PointSurface:
    """Gather point i's texture coordinates and tangent (VisiblePoints.surf: one element, unread,
    where no BSDF parameter is textured and none is anisotropic)."""
    if i < vp_surf.shape[0]:
        return vp_surf[i]
    return PointSurface()
