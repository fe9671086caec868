"""Sample warps and frames shared by the direct-light renderer and the photon mapper (below
both, so neither imports the other for them)."""
from __future__ import annotations

import warp as wp


@wp.func
def coordinate_system(n: wp.vec3):
    """(s, t): the tangents that complete the unit normal n to a right-handed frame (Duff et al.
    2017, branchless; Mitsuba's coordinate_system, so anisotropic BSDFs see its tangents)."""
    sign = 1.0
    if n[2] < 0.0:
        sign = -1.0
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    return wp.vec3(1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]), wp.vec3(b, sign + n[1] * n[1] * a, -n[1])


@wp.func
def onb_from(n: wp.vec3, local: wp.vec3) -> wp.vec3:
    """local (x, y, z) in the frame whose z axis is n (coordinate_system's tangents)."""
    s, t = coordinate_system(n)
    return s * local[0] + t * local[1] + n * local[2]


@wp.func
def to_local(v: wp.vec3, s: wp.vec3, t: wp.vec3, n: wp.vec3, zs: float) -> wp.vec3:
    """v in the frame (s, t, zs n): a two-sided BSDF seen from the back flips z alone (Mitsuba)."""
    return wp.vec3(wp.dot(v, s), wp.dot(v, t), zs * wp.dot(v, n))


@wp.func
def to_world(v: wp.vec3, s: wp.vec3, t: wp.vec3, n: wp.vec3, zs: float) -> wp.vec3:
    return s * v[0] + t * v[1] + n * (zs * v[2])


@wp.func
def cosine_hemisphere(u: float, v: float) -> wp.vec3:
    """Cosine-weighted direction about +z (pdf cos/pi); polar map, continuous in v."""
    r = wp.sqrt(u)
    phi = 2.0 * wp.pi * v
    return wp.vec3(r * wp.cos(phi), r * wp.sin(phi), wp.sqrt(wp.max(0.0, 1.0 - u)))


@wp.func
def square_to_uniform_disk_concentric(u: wp.vec2) -> wp.vec2:
    """Shirley-Chiu concentric map in Dave Cline's low-branch form (Mitsuba's warp.h)."""
    x = 2.0 * u[0] - 1.0
    y = 2.0 * u[1] - 1.0
    r = x
    rp = y
    q13 = wp.abs(x) < wp.abs(y)
    if q13:
        r = y
        rp = x
    phi = 0.25 * wp.pi * rp / r
    if q13:
        phi = 0.5 * wp.pi - phi
    if x == 0.0 and y == 0.0:
        phi = 0.0
    return wp.vec2(r * wp.cos(phi), r * wp.sin(phi))
