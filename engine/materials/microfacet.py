"""Mitsuba 3's MicrofacetDistribution (include/mitsuba/render/microfacet.h) and the Fresnel and
warp helpers its BSDFs share (fresnel.h, core/warp.h), as Warp functions in the local shading
frame (z = shading normal), float32 like Mitsuba's scalar_rgb variant.

Beckmann and GGX (Trowbridge-Reitz) after Walter et al. 2007; visible-normal sampling after
Heitz & d'Eon 2014, with Jakob's numerical Beckmann inversion and Heitz 2018's GGX routine, as
Mitsuba does it. Dr.Jit's erfinv (Giles 2010) is ported so that the Beckmann inversion rounds
like Mitsuba's. A numpy float32 mirror of the visible-normal sampler feeds roughplastic's
table precomputation on the host (plastic.py).

Also here, because every BSDF module returns it: `BsdfSample` and the lobe codes, which are
Mitsuba's BSDFFlags bit values so a sample's `lobe` equals Mitsuba's `bs.sampled_type`.
"""
from __future__ import annotations

import math

import numpy as np
import warp as wp

from ..sampling import square_to_uniform_disk_concentric  # noqa: F401  (re-exported: the warps use it)

BECKMANN = 0
GGX = 1

# Lobe codes: Mitsuba's BSDFFlags bits (render/bsdf.h). Null is thindielectric's straight-through
# transmission (wo = -wi), a Dirac like the Delta lobes.
LOBE_NONE = 0
LOBE_NULL = 1
LOBE_DIFFUSE_REFLECTION = 2
LOBE_DIFFUSE_TRANSMISSION = 4
LOBE_GLOSSY_REFLECTION = 8
LOBE_GLOSSY_TRANSMISSION = 16
LOBE_DELTA_REFLECTION = 32
LOBE_DELTA_TRANSMISSION = 64
LOBE_REFLECTION = LOBE_DIFFUSE_REFLECTION | LOBE_GLOSSY_REFLECTION | LOBE_DELTA_REFLECTION
LOBE_TRANSMISSION = LOBE_NULL | LOBE_DIFFUSE_TRANSMISSION | LOBE_GLOSSY_TRANSMISSION | LOBE_DELTA_TRANSMISSION
LOBE_DIFFUSE = LOBE_DIFFUSE_REFLECTION | LOBE_DIFFUSE_TRANSMISSION
LOBE_GLOSSY = LOBE_GLOSSY_REFLECTION | LOBE_GLOSSY_TRANSMISSION
LOBE_DELTA = LOBE_NULL | LOBE_DELTA_REFLECTION | LOBE_DELTA_TRANSMISSION

INV_PI = wp.constant(1.0 / math.pi)
INV_SQRT_PI = wp.constant(1.0 / math.sqrt(math.pi))
_LOBE_DELTA = wp.constant(LOBE_DELTA)
_LOBE_TRANSMISSION = wp.constant(LOBE_TRANSMISSION)
_LOBE_DIFFUSE = wp.constant(LOBE_DIFFUSE)
_LOBE_GLOSSY = wp.constant(LOBE_GLOSSY)
_BECKMANN = wp.constant(BECKMANN)
_EPS_F32 = wp.constant(2.0 ** -24)   # dr::Epsilon<float>

# Giles' single-precision erfinv fits, as in drjit/math.h
_ERFINV_P1 = (1.50140941, 0.246640727, -0.00417768164, -0.00125372503, 0.00021858087,
              -4.39150654e-06, -3.5233877e-06, 3.43273939e-07, 2.81022636e-08)
_ERFINV_P2 = (2.83297682, 1.00167406, 0.00943887047, -0.0076224613, 0.00573950773,
              -0.00367342844, 0.00134934322, 0.000100950558, -0.000200214257)


@wp.struct
class BsdfSample:
    """Mitsuba's BSDFSample3f plus the sample weight (bsdf value / pdf, cosine included)."""
    wo: wp.vec3
    weight: wp.vec3
    pdf: float        # solid-angle density; for a Dirac lobe the probability of picking it
    eta: float        # relative IOR along the sampled path (1 for reflection)
    lobe: int         # LOBE_* code (Mitsuba's sampled_type); LOBE_NONE: no valid sample
    component: int    # Mitsuba's sampled_component


@wp.struct
class MicrofacetDistribution:
    type: int          # BECKMANN / GGX
    alpha_u: float
    alpha_v: float
    sample_visible: int


# ---------------------------------------------------------------------------------------------
# small Dr.Jit / Mitsuba helpers

@wp.func
def safe_sqrt(x: float) -> float:
    return wp.sqrt(wp.max(x, 0.0))


@wp.func
def mulsign(a: float, b: float) -> float:
    """dr::mulsign: a with its sign flipped where b is negative."""
    if b < 0.0:
        return -a
    return a


@wp.func
def mulsign_vec(v: wp.vec3, b: float) -> wp.vec3:
    if b < 0.0:
        return -v
    return v


@wp.func
def erfinv_drjit(x: float) -> float:
    """Dr.Jit's erfinv (Giles, 'Approximating the erfinv function', 2010)."""
    w = -wp.log((1.0 - x) * (1.0 + x))
    r = float(0.0)
    if w < 5.0:
        w1 = w - 2.5
        r = 2.81022636e-08
        r = r * w1 + 3.43273939e-07
        r = r * w1 - 3.5233877e-06
        r = r * w1 - 4.39150654e-06
        r = r * w1 + 0.00021858087
        r = r * w1 - 0.00125372503
        r = r * w1 - 0.00417768164
        r = r * w1 + 0.246640727
        r = r * w1 + 1.50140941
    else:
        w2 = wp.sqrt(w) - 3.0
        r = -0.000200214257
        r = r * w2 + 0.000100950558
        r = r * w2 + 0.00134934322
        r = r * w2 - 0.00367342844
        r = r * w2 + 0.00573950773
        r = r * w2 - 0.0076224613
        r = r * w2 + 0.00943887047
        r = r * w2 + 1.00167406
        r = r * w2 + 2.83297682
    return r * x


@wp.func
def square_to_cosine_hemisphere(u: wp.vec2) -> wp.vec3:
    """Mitsuba's cosine warp (concentric disk lifted to the hemisphere); pdf = z / pi."""
    p = square_to_uniform_disk_concentric(u)
    return wp.vec3(p[0], p[1], safe_sqrt(1.0 - wp.dot(p, p)))


@wp.func
def fresnel(cos_theta_i: float, eta: float):
    """Mitsuba's fresnel(): (F, cos_theta_t, eta_it, eta_ti); cos_theta_i signed, TIR gives F = 1."""
    rcp_eta = 1.0 / eta
    eta_it = eta
    eta_ti = rcp_eta
    if cos_theta_i < 0.0:
        eta_it = rcp_eta
        eta_ti = eta
    cos_theta_t_sqr = 1.0 - (1.0 - cos_theta_i * cos_theta_i) * (eta_ti * eta_ti)
    ci = wp.abs(cos_theta_i)
    ct = safe_sqrt(cos_theta_t_sqr)
    a_s = (ci - eta_it * ct) / (eta_it * ct + ci)
    a_p = (ct - eta_it * ci) / (eta_it * ci + ct)
    r = 0.5 * (a_s * a_s + a_p * a_p)
    if eta == 1.0:
        r = 0.0
    elif ci == 0.0:
        r = 1.0
    cos_theta_t = ct
    if cos_theta_i >= 0.0:
        cos_theta_t = -ct
    return r, cos_theta_t, eta_it, eta_ti


@wp.func
def fresnel_conductor1(ci: float, eta_r: float, eta_i: float) -> float:
    """Mitsuba's fresnel_conductor() for one channel (Moeller 1988); assumes ci > 0."""
    ci2 = ci * ci
    si2 = 1.0 - ci2
    si4 = si2 * si2
    temp_1 = eta_r * eta_r - eta_i * eta_i - si2
    a_2_pb_2 = safe_sqrt(temp_1 * temp_1 + 4.0 * eta_i * eta_i * eta_r * eta_r)
    a = safe_sqrt(0.5 * (a_2_pb_2 + temp_1))
    term_1 = a_2_pb_2 + ci2
    term_2 = 2.0 * ci * a
    r_s = (term_1 - term_2) / (term_1 + term_2)
    term_3 = a_2_pb_2 * ci2 + si4
    term_4 = term_2 * si2
    r_p = r_s * (term_3 - term_4) / (term_3 + term_4)
    return 0.5 * (r_s + r_p)


@wp.func
def fresnel_conductor(ci: float, eta: wp.vec3, k: wp.vec3) -> wp.vec3:
    return wp.vec3(fresnel_conductor1(ci, eta[0], k[0]), fresnel_conductor1(ci, eta[1], k[1]),
                   fresnel_conductor1(ci, eta[2], k[2]))


@wp.func
def reflect_local(wi: wp.vec3) -> wp.vec3:
    """Mirror about the shading normal (Mitsuba's reflect(wi))."""
    return wp.vec3(-wi[0], -wi[1], wi[2])


@wp.func
def reflect(wi: wp.vec3, m: wp.vec3) -> wp.vec3:
    return m * (2.0 * wp.dot(wi, m)) - wi


@wp.func
def refract_local(wi: wp.vec3, cos_theta_t: float, eta_ti: float) -> wp.vec3:
    return wp.vec3(-eta_ti * wi[0], -eta_ti * wi[1], cos_theta_t)


@wp.func
def refract(wi: wp.vec3, m: wp.vec3, cos_theta_t: float, eta_ti: float) -> wp.vec3:
    """Refraction about microfacet normal m; cos_theta_t, eta_ti as fresnel() returns them."""
    return m * (wp.dot(wi, m) * eta_ti + cos_theta_t) - wi * eta_ti


# ---------------------------------------------------------------------------------------------
# lobe-code predicates

@wp.func
def lobe_is_delta(lobe: int) -> bool:
    return (lobe & _LOBE_DELTA) != 0


@wp.func
def lobe_is_transmission(lobe: int) -> bool:
    return (lobe & _LOBE_TRANSMISSION) != 0


@wp.func
def lobe_is_diffuse(lobe: int) -> bool:
    return (lobe & _LOBE_DIFFUSE) != 0


@wp.func
def lobe_is_glossy(lobe: int) -> bool:
    return (lobe & _LOBE_GLOSSY) != 0


# ---------------------------------------------------------------------------------------------
# the distribution

@wp.func
def distribution(dist_type: int, alpha_u: float, alpha_v: float, sample_visible: int) -> MicrofacetDistribution:
    """The MicrofacetDistribution constructor: roughness clamped to 1e-4 (configure())."""
    d = MicrofacetDistribution()
    d.type = dist_type
    d.alpha_u = wp.max(alpha_u, 1e-4)
    d.alpha_v = wp.max(alpha_v, 1e-4)
    d.sample_visible = sample_visible
    return d


@wp.func
def scale_alpha(d: MicrofacetDistribution, value: float) -> MicrofacetDistribution:
    """Walter et al.'s sampling-roughness widening (roughdielectric without visible sampling)."""
    s = MicrofacetDistribution()
    s.type = d.type
    s.alpha_u = d.alpha_u * value
    s.alpha_v = d.alpha_v * value
    s.sample_visible = d.sample_visible
    return s


@wp.func
def eval(d: MicrofacetDistribution, m: wp.vec3) -> float:
    """D(m), the microfacet normal distribution."""
    alpha_uv = d.alpha_u * d.alpha_v
    cos_theta = m[2]
    cos_theta_2 = cos_theta * cos_theta
    xu = m[0] / d.alpha_u
    yv = m[1] / d.alpha_v
    result = float(0.0)
    if d.type == _BECKMANN:
        result = wp.exp(-(xu * xu + yv * yv) / cos_theta_2) / (wp.pi * alpha_uv * cos_theta_2 * cos_theta_2)
    else:
        t = xu * xu + yv * yv + m[2] * m[2]
        result = 1.0 / (wp.pi * alpha_uv * t * t)
    # 'Prevent potential numerical issues in other stages of the model'
    if result * cos_theta > 1e-20:
        return result
    return 0.0


@wp.func
def smith_g1(d: MicrofacetDistribution, v: wp.vec3, m: wp.vec3) -> float:
    """Smith's shadowing-masking term for one direction (Beckmann: Walter's rational fit)."""
    xy_alpha_2 = (d.alpha_u * v[0]) * (d.alpha_u * v[0]) + (d.alpha_v * v[1]) * (d.alpha_v * v[1])
    tan_theta_alpha_2 = xy_alpha_2 / (v[2] * v[2])
    result = float(0.0)
    if d.type == _BECKMANN:
        a = 1.0 / wp.sqrt(tan_theta_alpha_2)
        a_sqr = a * a
        if a >= 1.6:
            result = 1.0
        else:
            result = (3.535 * a + 2.181 * a_sqr) / (1.0 + 2.276 * a + 2.577 * a_sqr)
    else:
        result = 2.0 / (1.0 + wp.sqrt(1.0 + tan_theta_alpha_2))
    if xy_alpha_2 == 0.0:
        result = 1.0
    # can't see the back of a microfacet from the front and vice versa
    if wp.dot(v, m) * v[2] <= 0.0:
        result = 0.0
    return result


@wp.func
def G(d: MicrofacetDistribution, wi: wp.vec3, wo: wp.vec3, m: wp.vec3) -> float:
    """Smith's separable shadowing-masking."""
    return smith_g1(d, wi, m) * smith_g1(d, wo, m)


@wp.func
def pdf(d: MicrofacetDistribution, wi: wp.vec3, m: wp.vec3) -> float:
    """Density of sample() over microfacet normals (wi only matters for visible sampling)."""
    result = eval(d, m)
    if d.sample_visible != 0:
        result = result * smith_g1(d, wi, m) * wp.abs(wp.dot(wi, m)) / wi[2]
    else:
        result = result * m[2]
    return result


@wp.func
def sample_visible_11(d: MicrofacetDistribution, cos_theta_i: float, u: wp.vec2) -> wp.vec2:
    """Slopes of visible normals of the alpha = 1 distribution seen from cos_theta_i."""
    if d.type == _BECKMANN:
        # Jakob's numerical inversion, parameterised in the erf() domain
        tan_theta_i = safe_sqrt(1.0 - cos_theta_i * cos_theta_i) / cos_theta_i
        cot_theta_i = 1.0 / tan_theta_i
        maxval = wp.erf(cot_theta_i)
        sx = wp.max(wp.min(u[0], 1.0 - 1e-6), 1e-6)
        sy = wp.max(wp.min(u[1], 1.0 - 1e-6), 1e-6)
        x = maxval - (maxval + 1.0) * wp.erf(wp.sqrt(-wp.log(sx)))
        sx = sx * (1.0 + maxval + INV_SQRT_PI * tan_theta_i * wp.exp(-cot_theta_i * cot_theta_i))
        for _i in range(3):
            slope = erfinv_drjit(x)
            value = 1.0 + x + INV_SQRT_PI * tan_theta_i * wp.exp(-slope * slope) - sx
            derivative = 1.0 - slope * tan_theta_i
            x = x - value / derivative
        return wp.vec2(erfinv_drjit(x), erfinv_drjit(2.0 * sy - 1.0))
    # GGX (Heitz 2018): choose a projection direction and re-scale the sample
    p = square_to_uniform_disk_concentric(u)
    s = 0.5 * (1.0 + cos_theta_i)
    py = safe_sqrt(1.0 - p[0] * p[0]) * (1.0 - s) + p[1] * s
    x = p[0]
    y = py
    z = safe_sqrt(1.0 - (x * x + y * y))
    sin_theta_i = safe_sqrt(1.0 - cos_theta_i * cos_theta_i)
    norm = 1.0 / (sin_theta_i * y + cos_theta_i * z)
    return wp.vec2((cos_theta_i * y - sin_theta_i * z) * norm, x * norm)


@wp.func
def sample(d: MicrofacetDistribution, wi: wp.vec3, u: wp.vec2):
    """Draw a microfacet normal: (m, pdf over normals)."""
    if d.sample_visible == 0:
        sin_phi = float(0.0)
        cos_phi = float(0.0)
        alpha_2 = float(0.0)
        if d.alpha_u == d.alpha_v:
            phi = 2.0 * wp.pi * u[1]
            sin_phi = wp.sin(phi)
            cos_phi = wp.cos(phi)
            alpha_2 = d.alpha_u * d.alpha_u
        else:
            ratio = d.alpha_v / d.alpha_u
            tmp = ratio * wp.tan(2.0 * wp.pi * u[1])
            cos_phi = mulsign(1.0 / wp.sqrt(tmp * tmp + 1.0), wp.abs(u[1] - 0.5) - 0.25)
            sin_phi = cos_phi * tmp
            cu = cos_phi / d.alpha_u
            sv = sin_phi / d.alpha_v
            alpha_2 = 1.0 / (cu * cu + sv * sv)
        cos_theta = float(0.0)
        cos_theta_2 = float(0.0)
        p = float(0.0)
        if d.type == _BECKMANN:
            cos_theta = 1.0 / wp.sqrt(1.0 - alpha_2 * wp.log(1.0 - u[0]))
            cos_theta_2 = cos_theta * cos_theta
            cos_theta_3 = wp.max(cos_theta_2 * cos_theta, 1e-20)
            p = (1.0 - u[0]) / (wp.pi * d.alpha_u * d.alpha_v * cos_theta_3)
        else:
            tan_theta_m_2 = alpha_2 * u[0] / (1.0 - u[0])
            cos_theta = 1.0 / wp.sqrt(1.0 + tan_theta_m_2)
            cos_theta_2 = cos_theta * cos_theta
            temp = 1.0 + tan_theta_m_2 / alpha_2
            cos_theta_3 = wp.max(cos_theta_2 * cos_theta, 1e-20)
            p = 1.0 / (wp.pi * d.alpha_u * d.alpha_v * cos_theta_3 * temp * temp)
        sin_theta = safe_sqrt(1.0 - cos_theta_2)
        return wp.vec3(cos_phi * sin_theta, sin_phi * sin_theta, cos_theta), p
    # visible normals (Heitz & d'Eon 2014): stretch, sample the alpha = 1 slopes, unstretch
    wi_p = wp.normalize(wp.vec3(d.alpha_u * wi[0], d.alpha_v * wi[1], wi[2]))
    sin_theta_2 = wi_p[0] * wi_p[0] + wi_p[1] * wi_p[1]
    cos_phi = float(1.0)
    sin_phi = float(0.0)
    if wp.abs(sin_theta_2) > 4.0 * _EPS_F32:
        inv_sin_theta = 1.0 / wp.sqrt(sin_theta_2)
        cos_phi = wp.clamp(wi_p[0] * inv_sin_theta, -1.0, 1.0)
        sin_phi = wp.clamp(wi_p[1] * inv_sin_theta, -1.0, 1.0)
    slope = sample_visible_11(d, wi_p[2], u)
    sx = (cos_phi * slope[0] - sin_phi * slope[1]) * d.alpha_u
    sy = (sin_phi * slope[0] + cos_phi * slope[1]) * d.alpha_v
    m = wp.normalize(wp.vec3(-sx, -sy, 1.0))
    p = eval(d, m) * smith_g1(d, wi, m) * wp.abs(wp.dot(wi, m)) / wi[2]
    return m, p


# ---------------------------------------------------------------------------------------------
# host mirror (numpy float32, isotropic, visible sampling) for roughplastic's precomputation

def np_erfinv(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = -np.log((np.float32(1) - x) * (np.float32(1) + x))
        w1 = w - np.float32(2.5)
        w2 = np.sqrt(w) - np.float32(3)
    p1 = np.full_like(x, _ERFINV_P1[-1])
    for c in _ERFINV_P1[-2::-1]:
        p1 = p1 * w1 + np.float32(c)
    p2 = np.full_like(x, _ERFINV_P2[-1])
    for c in _ERFINV_P2[-2::-1]:
        p2 = p2 * w2 + np.float32(c)
    return np.where(w < 5, p1, p2).astype(np.float32) * x


def np_erf(x: np.ndarray) -> np.ndarray:
    """erf to float32 rounding (Mitsuba's Dr.Jit fit is within 4 ulp of it); few distinct x here."""
    x = np.asarray(x, np.float32)
    u, inv = np.unique(x, return_inverse=True)
    return np.array([math.erf(float(v)) for v in u], np.float32)[inv].reshape(x.shape)


def np_fresnel(cos_theta_i, eta: float):
    """fresnel() in numpy float32: (F, cos_theta_t, eta_it, eta_ti)."""
    ci_s = np.asarray(cos_theta_i, np.float32)
    eta = np.float32(eta)
    rcp = np.float32(1) / eta
    outside = ci_s >= 0
    eta_it = np.where(outside, eta, rcp).astype(np.float32)
    eta_ti = np.where(outside, rcp, eta).astype(np.float32)
    ct2 = np.float32(1) - (np.float32(1) - ci_s * ci_s) * (eta_ti * eta_ti)
    ci = np.abs(ci_s)
    ct = np.sqrt(np.maximum(ct2, np.float32(0)))
    with np.errstate(divide="ignore", invalid="ignore"):
        a_s = (ci - eta_it * ct) / (eta_it * ct + ci)
        a_p = (ct - eta_it * ci) / (eta_it * ci + ct)
    r = np.float32(0.5) * (a_s * a_s + a_p * a_p)
    r = np.where(eta == 1, np.float32(0), np.where(ci == 0, np.float32(1), r)).astype(np.float32)
    return r, np.where(outside, -ct, ct).astype(np.float32), eta_it, eta_ti


def np_smith_g1(dist: int, alpha: float, v, m) -> np.ndarray:
    a_ = np.float32(alpha)
    xy = (a_ * v[0]) ** 2 + (a_ * v[1]) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t = xy / (v[2] * v[2])
        if dist == BECKMANN:
            a = np.float32(1) / np.sqrt(t)
            a2 = a * a
            r = np.where(a >= np.float32(1.6), np.float32(1),
                         (np.float32(3.535) * a + np.float32(2.181) * a2)
                         / (np.float32(1) + np.float32(2.276) * a + np.float32(2.577) * a2))
        else:
            r = np.float32(2) / (np.float32(1) + np.sqrt(np.float32(1) + t))
    r = np.where(xy == 0, np.float32(1), r)
    dot = v[0] * m[0] + v[1] * m[1] + v[2] * m[2]
    return np.where(dot * v[2] <= 0, np.float32(0), r).astype(np.float32)


def np_sample_visible(dist: int, alpha: float, wi, u0, u1):
    """Visible-normal sample() of an isotropic distribution; wi (3, N), u0/u1 (N,) -> m (3, N)."""
    f = np.float32
    a = f(max(np.float32(alpha), f(1e-4)))
    wx, wy, wz = a * wi[0], a * wi[1], wi[2]
    inv = f(1) / np.sqrt(wx * wx + wy * wy + wz * wz)
    wx, wy, wz = wx * inv, wy * inv, wz * inv
    st2 = wx * wx + wy * wy
    with np.errstate(divide="ignore", invalid="ignore"):
        ist = f(1) / np.sqrt(st2)
        small = np.abs(st2) <= f(4 * 2.0 ** -24)
        cos_phi = np.where(small, f(1), np.clip(wx * ist, f(-1), f(1)))
        sin_phi = np.where(small, f(0), np.clip(wy * ist, f(-1), f(1)))
        ci = wz
        if dist == BECKMANN:
            tan_i = np.sqrt(np.maximum(f(1) - ci * ci, f(0))) / ci
            cot_i = f(1) / tan_i
            maxval = np_erf(cot_i)
            sx = np.maximum(np.minimum(u0, f(1 - 1e-6)), f(1e-6)).astype(f)
            sy = np.maximum(np.minimum(u1, f(1 - 1e-6)), f(1e-6)).astype(f)
            x = maxval - (maxval + f(1)) * np_erf(np.sqrt(-np.log(sx)))
            sx = sx * (f(1) + maxval + f(INV_SQRT_PI) * tan_i * np.exp(-cot_i * cot_i))
            for _ in range(3):
                slope = np_erfinv(x)
                value = f(1) + x + f(INV_SQRT_PI) * tan_i * np.exp(-slope * slope) - sx
                x = x - value / (f(1) - slope * tan_i)
            s0, s1 = np_erfinv(x), np_erfinv(f(2) * sy - f(1))
        else:
            x0, y0 = f(2) * u0 - f(1), f(2) * u1 - f(1)
            q13 = np.abs(x0) < np.abs(y0)
            r = np.where(q13, y0, x0)
            rp = np.where(q13, x0, y0)
            phi = f(0.25 * math.pi) * rp / r
            phi = np.where(q13, f(0.5 * math.pi) - phi, phi)
            phi = np.where((x0 == 0) & (y0 == 0), f(0), phi).astype(f)
            px, py = r * np.cos(phi), r * np.sin(phi)
            s = f(0.5) * (f(1) + ci)
            py = np.sqrt(np.maximum(f(1) - px * px, f(0))) * (f(1) - s) + py * s
            z = np.sqrt(np.maximum(f(1) - (px * px + py * py), f(0)))
            sin_i = np.sqrt(np.maximum(f(1) - ci * ci, f(0)))
            norm = f(1) / (sin_i * py + ci * z)
            s0, s1 = (ci * py - sin_i * z) * norm, px * norm
    sx_ = (cos_phi * s0 - sin_phi * s1) * a
    sy_ = (sin_phi * s0 + cos_phi * s1) * a
    inv = f(1) / np.sqrt(sx_ * sx_ + sy_ * sy_ + f(1))
    return np.stack([-sx_ * inv, -sy_ * inv, inv]).astype(f)
