"""Photon emission and tracing (paper sections 3 and 5), all on the device.

Photon record, structure of arrays, PHOTON_BYTES = 56 bytes per photon (the paper's 56):
    pos    vec4   16  position (the hit point; while in flight, the next ray's origin) and, in w,
                      the path segments from the light: a gather reads both with one 16-byte load
    dir    vec3   12  direction of travel (the incoming direction at the hit)
    power  vec3   12  flux carried, W, in the same units as Mitsuba (RGB)
    cell   int32   4  photon-index cell (engine/gather.py), the sort key
    prim   int32   4  triangle hit (surface info: material, normal)
    flags  int32   4  bits 0-15: path segments from the light (saturating); bits 16-17: state
    id     int32   4  photon number within its pass: its random stream and its emission group
The working set of a block adds SCRATCH_BYTES = 48 per photon (one vec4, one vec3 and one
int32 buffer that the index permutes into, the radix sort's double-length key and value
arrays), so a block of n photons needs n * WORK_BYTES = 104 n bytes.

Generations (paper section 5): a block is emitted, traced to its first hit, indexed and
gathered; the survivors are then bounced in place (same slots, same memory), traced,
indexed and gathered again, until none is left or the depth limit is reached. The index
sort puts stored photons first, photons still in flight (specular hits) next and dead ones
last, so each generation runs on a shrinking prefix of the block.

Depth (Mitsuba's max_depth = D counts every segment of a path, the camera's included): a
photon that reached a diffuse surface after s segments from the light joins an eye path of
e segments (1 for a surface seen directly, +1 per specular bounce of the eye) into a path of
s + e segments, so the gather uses it only where s <= D - e, and photons are traced up to
D - 1 segments. D = -1 is Mitsuba's "unlimited" (Russian roulette ends the paths).

Coherent emission (paper section 3): photons come in groups of GROUP_SIZE = 32 consecutive
ids. A group shares one light sample (the emitter, and for an area light the triangle),
and one base point (u0, v0) of the direction's square sample; photon j of the group uses
    (u, v) = frac((u0, v0) + delta_j),  delta_j = cone * (xi1 - 1/2, (xi2 - 1/2) / (2 pi)),
with its own (xi1, xi2), mapped through the usual warp (cosine hemisphere about the front
normal for area lights, uniform sphere for point lights); its position on the triangle is
its own uniform sample. The directions of a group thus spread over about `cone` radians.
Unbiased: (u0, v0) is uniform on the torus [0,1)^2 and independent of delta_j, so
frac((u0, v0) + delta_j) is exactly uniform for every photon (a Cranley-Patterson rotation),
and the shared light sample has, for every photon, the probability of an independent one;
each photon therefore has exactly the distribution of an independently emitted photon and
the sum over photons has the right expectation; the group only correlates the photons
(more variance, no bias). Diffuse bounces reuse the scheme (paper: "same for reflected
photons"): a group draws a fresh base point per generation, independent of the photons'
state, and each photon maps its shifted sample in its own surface frame.
"""
from __future__ import annotations

import functools

import numpy as np
import warp as wp

from .direct import sample_cdf, sample_triangle
from .errors import PhotonbenchError
from .photon_bsdf import (Surfaces, cosine_hemisphere, fresnel_conductor, fresnel_dielectric, offset_origin,
                          onb_from, reflect, refract, uniform_sphere)
from .scene import DIELECTRIC, DIFFUSE, MIRROR
from .textures import diffuse_albedo
from .traversal.common import KdAccel, Side, geometric_normal

PHOTON_FIELDS = (("pos", wp.vec4), ("dir", wp.vec3), ("power", wp.vec3), ("cell", wp.int32),
                 ("prim", wp.int32), ("flags", wp.int32), ("id", wp.int32))
PHOTON_BYTES = 56
SCRATCH_BYTES = 16 + 12 + 4 + 2 * 4 + 2 * 4
WORK_BYTES = PHOTON_BYTES + SCRATCH_BYTES
GROUP_SIZE = 32
GROUP = wp.constant(GROUP_SIZE)

SEG_MASK = wp.constant(0xFFFF)
STATE_SHIFT = wp.constant(16)
DEAD = wp.constant(0)       # absorbed, escaped, or seen from the back of a one-sided surface
FLIGHT = wp.constant(1)     # emitted or bounced, or at a specular hit: traced next generation
STORED = wp.constant(2)     # at a diffuse hit: in the photon map, and bounced next generation
UNLIMITED = 1 << 30         # max_depth -1


@wp.func
def photon_state(flags: int) -> int:
    return (flags >> STATE_SHIFT) & 3


@wp.func
def photon_segments(flags: int) -> int:
    return flags & SEG_MASK


@wp.func
def make_flags(segments: int, state: int) -> int:
    return wp.min(segments, SEG_MASK) | (state << STATE_SHIFT)


# -- lights -------------------------------------------------------------------------------
@wp.struct
class PhotonLights:
    cdf: wp.array(dtype=wp.float32)        # emitters chosen in proportion to their power
    prim: wp.array(dtype=wp.int32)         # triangle, or -1 - k for point light k
    power_over_pdf: wp.array(dtype=wp.vec3)  # Phi_e / p_e (divided by the photon count at emission)
    point_pos: wp.array(dtype=wp.vec3)
    count: int
    env_centre: wp.vec3                    # constant environment: the scene's bounding sphere
    env_radius: float


ENV_CODE = wp.constant(-(1 << 30))         # light code of the constant environment


def env_sphere(scene) -> tuple[np.ndarray, float]:
    """Centre and radius of the sphere that bounds the scene (photons from the environment
    enter through a disk of this radius facing the sphere)."""
    lo, hi = scene.bounds.astype(np.float64)
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2 * 1.001 + 1e-6


def light_powers(scene) -> tuple[np.ndarray, np.ndarray]:
    """(prim code, RGB power Phi in W) of every emitter: 4 pi I for point lights,
    pi * A * L for area-light triangles (a Lambertian emitter, front side only) and, for a
    constant environment L, the flux through the bounding sphere's cross-section from all
    directions, 4 pi * pi R^2 * L (ENV_CODE)."""
    codes, power = [], []
    env = getattr(scene, "env_radiance", None)
    if env is not None and float(np.max(env)) > 0:
        _, r = env_sphere(scene)
        codes.append(int(ENV_CODE))
        power.append(4 * np.pi * np.pi * r * r * np.asarray(env, np.float64))
    for k, inten in enumerate(scene.point_intensity):
        codes.append(-1 - k)
        power.append(4.0 * np.pi * inten.astype(np.float64))
    emit = np.flatnonzero(scene.tri_emission.max(1) > 0)
    if len(emit):
        e0, e1, e2 = (a[emit].astype(np.float64) for a in (scene.v0, scene.v1, scene.v2))
        area = 0.5 * np.linalg.norm(np.cross(e1 - e0, e2 - e0), axis=1)
        codes.extend(emit.tolist())
        power.extend(list(np.pi * area[:, None] * scene.tri_emission[emit].astype(np.float64)))
    return np.array(codes, np.int32), np.array(power, np.float64).reshape(-1, 3)


def total_power(scene) -> float:
    """Scalar (RGB mean) power of all emitters, W."""
    _, p = light_powers(scene)
    return float(p.mean(1).sum()) if len(p) else 0.0


def upload_lights(scene, device) -> PhotonLights:
    codes, power = light_powers(scene)
    scalar = power.mean(1)
    keep = scalar > 0
    codes, power, scalar = codes[keep], power[keep], scalar[keep]
    if not len(codes):
        raise PhotonbenchError(f"photon mapping: scene '{scene.name}' has no lights (no point light and no "
                               f"emitting triangle with non-zero power)")
    total = scalar.sum()
    cdf = np.cumsum(scalar) / total
    cdf[-1] = 1.0
    lights = PhotonLights()
    lights.cdf = wp.array(cdf.astype(np.float32), dtype=wp.float32, device=device)
    lights.prim = wp.array(codes, dtype=wp.int32, device=device)
    lights.power_over_pdf = wp.array((power / (scalar / total)[:, None]).astype(np.float32), dtype=wp.vec3,
                                     device=device)
    pp = scene.point_pos if len(scene.point_pos) else np.zeros((1, 3), np.float32)
    lights.point_pos = wp.array(np.ascontiguousarray(pp, np.float32), dtype=wp.vec3, device=device)
    lights.count = len(codes)
    c, r = env_sphere(scene)
    lights.env_centre = wp.vec3(*c.tolist())
    lights.env_radius = float(r)
    return lights


# -- the photon block -------------------------------------------------------------------------
class PhotonBlock:
    """Device buffers for `capacity` photons, reused by every generation, block and pass."""

    def __init__(self, capacity: int, device):
        self.capacity = int(capacity)
        self.device = device
        for name, dtype in PHOTON_FIELDS:
            setattr(self, name, wp.empty(self.capacity, dtype=dtype, device=device))
        self.scratch = {dt: wp.empty(self.capacity, dtype=dt, device=device) for dt in (wp.vec4, wp.vec3, wp.int32)}
        self.sort_keys = wp.empty(2 * self.capacity, dtype=wp.int32, device=device)
        self.sort_vals = wp.empty(2 * self.capacity, dtype=wp.int32, device=device)

    def permute(self, n: int, names=None):
        """Reorder the first n records by sort_vals[:n] (new slot j <- old slot sort_vals[j]):
        one copy per array into the scratch buffer, then the two swap roles. names: only
        these fields (the others are left in the old order: stale until the next emission)."""
        order = self.sort_vals
        for name, dtype in PHOTON_FIELDS:
            if name == "cell" or (names is not None and name not in names):
                continue  # the sorted keys are the cells: copied by the index
            src, dst = getattr(self, name), self.scratch[dtype]
            wp.launch(PERMUTE[dtype], n, inputs=[order, src, dst], device=self.device)
            self.scratch[dtype] = src
            setattr(self, name, dst)

    def numpy(self, n: int) -> dict:
        """The first n records on the host (tests, debugging)."""
        return {name: getattr(self, name).numpy()[:n] for name, _ in PHOTON_FIELDS}


@wp.kernel
def permute_vec3(order: wp.array(dtype=wp.int32), src: wp.array(dtype=wp.vec3), dst: wp.array(dtype=wp.vec3)):
    j = wp.tid()
    dst[j] = src[order[j]]


@wp.kernel
def permute_int(order: wp.array(dtype=wp.int32), src: wp.array(dtype=wp.int32), dst: wp.array(dtype=wp.int32)):
    j = wp.tid()
    dst[j] = src[order[j]]


@wp.kernel
def permute_vec4(order: wp.array(dtype=wp.int32), src: wp.array(dtype=wp.vec4), dst: wp.array(dtype=wp.vec4)):
    j = wp.tid()
    dst[j] = src[order[j]]


PERMUTE = {wp.vec4: permute_vec4, wp.vec3: permute_vec3, wp.int32: permute_int}


@wp.func
def xyz(p: wp.vec4) -> wp.vec3:
    return wp.vec3(p[0], p[1], p[2])


@wp.func
def with_segments(p: wp.vec3, segments: int) -> wp.vec4:
    return wp.vec4(p[0], p[1], p[2], float(wp.min(segments, SEG_MASK)))


# -- emission -------------------------------------------------------------------------------
@wp.func
def frac01(x: float) -> float:
    f = x - wp.floor(x)
    return wp.min(f, 0.99999994)  # frac of a tiny negative number rounds to 1.0


@wp.func
def square_sample(coherent: int, u0: float, v0: float, cone: float, xi1: float, xi2: float) -> wp.vec2:
    """The (u, v) sample of a direction: the group's base point (u0, v0) shifted by the
    photon's own small offset (coherent), or the photon's own point (xi1, xi2); uniform
    either way. (Random numbers are drawn by the kernels: a wp.func gets a copy of the state.)"""
    if coherent == 0:
        return wp.vec2(xi1, xi2)
    return wp.vec2(frac01(u0 + cone * (xi1 - 0.5)), frac01(v0 + cone * (xi2 - 0.5) / (2.0 * wp.pi)))


@wp.kernel
def emit_photons(lights: PhotonLights, accel: KdAccel, sf: Surfaces, id0: int, seed: int, group_seed: int,
                 coherent: int, cone: float, inv_count: float,
                 pos: wp.array(dtype=wp.vec4), dir: wp.array(dtype=wp.vec3), power: wp.array(dtype=wp.vec3),
                 prim: wp.array(dtype=wp.int32), flags: wp.array(dtype=wp.int32), ids: wp.array(dtype=wp.int32)):
    i = wp.tid()
    pid = id0 + i
    group = pid // GROUP
    rng = wp.rand_init(seed, pid)
    # The emitter and the direction's base point: the group's (coherent) or the photon's own.
    ul = wp.randf(rng)
    xi1 = wp.randf(rng)
    xi2 = wp.randf(rng)
    u0 = float(0.0)
    v0 = float(0.0)
    if coherent != 0:
        g = wp.rand_init(group_seed, group)
        ul = wp.randf(g)
        u0 = wp.randf(g)
        v0 = wp.randf(g)
    e = sample_cdf(lights.cdf, lights.count, ul)
    code = lights.prim[e]
    uv = square_sample(coherent, u0, v0, cone, xi1, xi2)
    o = wp.vec3(0.0)
    d = wp.vec3(0.0)
    if code == ENV_CODE:
        # Environment: a uniform direction, a uniform point on the disk of the bounding
        # sphere's radius that faces it, behind the scene.
        d = -uniform_sphere(uv[0], uv[1])
        r = lights.env_radius * wp.sqrt(wp.randf(rng))
        phi = 2.0 * wp.pi * wp.randf(rng)
        o = lights.env_centre - d * lights.env_radius + onb_from(d, wp.vec3(r * wp.cos(phi), r * wp.sin(phi), 0.0))
    elif code < 0:
        o = lights.point_pos[-1 - code]
        d = uniform_sphere(uv[0], uv[1])
    else:
        p0 = accel.v0[code]
        p1 = accel.v1[code]
        p2 = accel.v2[code]
        n = geometric_normal(p0, p1, p2)
        q = sample_triangle(p0, p1, p2, wp.randf(rng), wp.randf(rng))
        o = q + n * sf.eps
        d = wp.normalize(onb_from(n, cosine_hemisphere(uv[0], uv[1])))
    pos[i] = with_segments(o, 0)
    dir[i] = d
    power[i] = lights.power_over_pdf[e] * inv_count
    prim[i] = -1
    flags[i] = make_flags(0, FLIGHT)
    ids[i] = pid


# -- tracing: one segment per photon in flight ---------------------------------------------------
@wp.func
def photon_hit(accel: KdAccel, sf: Surfaces, o: wp.vec3, d: wp.vec3, t: float, hit: int, f: int,
               pos: wp.array(dtype=wp.vec4), prim: wp.array(dtype=wp.int32), flags: wp.array(dtype=wp.int32),
               i: int):
    """Photon i (state f, not dead) after its segment o + t d hit triangle `hit` (< 0: missed):
    stored at a diffuse front (or two-sided) hit, in flight after a specular one, dead otherwise."""
    seg = photon_segments(f) + 1
    state = DEAD
    if hit >= 0:
        n = geometric_normal(accel.v0[hit], accel.v1[hit], accel.v2[hit])
        front = wp.dot(n, d) < 0.0
        mat = sf.tri_material[hit]
        kind = sf.mat_kind[mat]
        if kind == DIELECTRIC:
            state = FLIGHT
        elif front or sf.mat_twosided[mat] != 0:  # one-sided BSDFs absorb from the back
            if kind == DIFFUSE:
                state = STORED
            else:
                state = FLIGHT
        pos[i] = with_segments(o + d * t, seg)
        prim[i] = hit
    flags[i] = make_flags(seg, state)


@functools.cache
def trace_kernel(walk):
    """The uber layout: walk and photon_hit in one kernel."""
    @wp.kernel(module="unique")
    def trace_photons(accel: KdAccel, sf: Surfaces, side: Side, pos: wp.array(dtype=wp.vec4),
                      dir: wp.array(dtype=wp.vec3), prim: wp.array(dtype=wp.int32),
                      flags: wp.array(dtype=wp.int32)):
        i = wp.tid()
        f = flags[i]
        if photon_state(f) == DEAD:
            return
        o = xyz(pos[i])
        d = dir[i]
        t, hit = walk(accel, side, 0, o, d, 0.0, 3.0e38)
        wp.atomic_add(side.rays, 0, wp.int64(1))
        photon_hit(accel, sf, o, d, t, hit, f, pos, prim, flags, i)
    return trace_photons


@wp.kernel
def photon_rays(pos: wp.array(dtype=wp.vec4), dir: wp.array(dtype=wp.vec3), flags: wp.array(dtype=wp.int32),
                o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32)):
    """Split and multipass layouts: the photons' next segments as rays (dead ones empty)."""
    i = wp.tid()
    o[i] = xyz(pos[i])
    d[i] = dir[i]
    t_max[i] = 3.0e38
    if photon_state(flags[i]) == DEAD:
        t_max[i] = 0.0


@wp.kernel
def apply_photon_hits(accel: KdAccel, sf: Surfaces, side: Side, o: wp.array(dtype=wp.vec3),
                      d: wp.array(dtype=wp.vec3), t: wp.array(dtype=wp.float32), hit: wp.array(dtype=wp.int32),
                      pos: wp.array(dtype=wp.vec4), prim: wp.array(dtype=wp.int32), flags: wp.array(dtype=wp.int32)):
    """Split and multipass layouts: photon_hit on what the layout's trace returned."""
    i = wp.tid()
    f = flags[i]
    if photon_state(f) == DEAD:
        return
    wp.atomic_add(side.rays, 0, wp.int64(1))
    photon_hit(accel, sf, o[i], d[i], t[i], hit[i], f, pos, prim, flags, i)


@wp.kernel
def bounce_photons(accel: KdAccel, sf: Surfaces, seed: int, group_seed: int, coherent: int, cone: float,
                   rr_depth: int, rr_power: float, pos: wp.array(dtype=wp.vec4), dir: wp.array(dtype=wp.vec3),
                   power: wp.array(dtype=wp.vec3), prim: wp.array(dtype=wp.int32),
                   flags: wp.array(dtype=wp.int32), ids: wp.array(dtype=wp.int32)):
    """Scatter every live photon once at its hit (in place); the next trace follows it."""
    i = wp.tid()
    f = flags[i]
    if photon_state(f) == DEAD:
        return
    pid = ids[i]
    rng = wp.rand_init(seed, pid)
    hit = prim[i]
    n = geometric_normal(accel.v0[hit], accel.v1[hit], accel.v2[hit])
    d = dir[i]
    mat = sf.tri_material[hit]
    kind = sf.mat_kind[mat]
    cos_i = -wp.dot(n, d)                      # > 0 on the front side
    pw = power[i]
    wo = wp.vec3(0.0)
    if kind == DIFFUSE:
        ns = n
        if cos_i < 0.0:
            ns = -n                            # two-sided: the side the photon arrived on
        xi1 = wp.randf(rng)
        xi2 = wp.randf(rng)
        u0 = float(0.0)
        v0 = float(0.0)
        if coherent != 0:
            g = wp.rand_init(group_seed, pid // GROUP)
            u0 = wp.randf(g)
            v0 = wp.randf(g)
        uv = square_sample(coherent, u0, v0, cone, xi1, xi2)
        wo = wp.normalize(onb_from(ns, cosine_hemisphere(uv[0], uv[1])))
        alb = diffuse_albedo(sf.tex, sf.mat_albedo[mat], mat, hit, accel.v0[hit], accel.v1[hit], accel.v2[hit],
                             xyz(pos[i]))
        pw = wp.cw_mul(pw, alb)  # f cos / pdf = albedo
    elif kind == MIRROR:
        ns = n
        if cos_i < 0.0:
            ns = -n
        wo = reflect(d, ns)
        pw = wp.cw_mul(pw, wp.cw_mul(sf.mat_albedo[mat], fresnel_conductor(wp.abs(cos_i), sf.mat_eta[mat], sf.mat_k[mat])))
    else:
        fr = fresnel_dielectric(cos_i, sf.mat_eta[mat][0])
        if wp.randf(rng) < fr[0]:
            wo = reflect(d, n)
        else:
            wo = wp.normalize(refract(-d, n, fr[1], fr[3]))  # flux: no 1/eta^2 (importance transport)
        # lobe chosen with its Fresnel probability: the weight is 1
    seg = photon_segments(f)
    state = FLIGHT
    if seg >= rr_depth:
        q = wp.min(wp.max(pw[0], wp.max(pw[1], pw[2])) / rr_power, 0.95)
        if wp.randf(rng) >= q:
            state = DEAD
        else:
            pw = pw / q
    if wp.max(pw[0], wp.max(pw[1], pw[2])) <= 0.0:
        state = DEAD
    pos[i] = with_segments(offset_origin(xyz(pos[i]), n, wo, sf.eps), seg)
    dir[i] = wo
    power[i] = pw
    flags[i] = make_flags(seg, state)
