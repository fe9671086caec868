"""Mitsuba 3's layered `plastic` (src/bsdfs/plastic.cpp), `roughplastic` (roughplastic.cpp) and
the `diffuse` base lobe they sit on (diffuse.cpp), radiance mode, local frame, one-sided.

A dielectric coating over a diffuse base: the base's light is attenuated by the coating's
transmittance on the way in and out and by internal re-reflections (the 1/(1 - R_int)
series). roughplastic integrates the rough coating's transmittance numerically when it is
built; `roughplastic_tables` repeats that precomputation on the host (numpy float32, the same
Gauss-Legendre rule and sample mapping as mitsuba/render/microfacet.h's eval_transmittance /
eval_reflectance) so that the table matches Mitsuba's.
"""
from __future__ import annotations

import functools

import numpy as np
import warp as wp

from . import microfacet as mf
from .microfacet import BsdfSample

ROUGH_TRANSMITTANCE_RES = 64   # MI_ROUGH_TRANSMITTANCE_RES
_RES = wp.constant(ROUGH_TRANSMITTANCE_RES)


@wp.struct
class DiffuseParams:
    reflectance: wp.vec3


@wp.struct
class PlasticParams:
    diffuse_reflectance: wp.vec3
    specular_reflectance: wp.vec3
    eta: float                        # int_ior / ext_ior
    nonlinear: int
    specular_sampling_weight: float
    fdr_int: float                    # diffuse Fresnel reflectance seen from inside, fdr(1/eta)


@wp.struct
class RoughPlasticParams:
    diffuse_reflectance: wp.vec3
    specular_reflectance: wp.vec3
    eta: float
    distribution: int
    alpha: float                      # isotropic only, as in Mitsuba
    sample_visible: int
    nonlinear: int
    specular_sampling_weight: float
    internal_reflectance: float
    external_transmittance: wp.array(dtype=float)   # ROUGH_TRANSMITTANCE_RES values from `offset`
    offset: int


# ---------------------------------------------------------------------------------------------
# diffuse

@wp.func
def eval(p: DiffuseParams, wi: wp.vec3, wo: wp.vec3) -> wp.vec3:
    if not (wi[2] > 0.0 and wo[2] > 0.0):
        return wp.vec3(0.0)
    return p.reflectance * (mf.INV_PI * wo[2])


@wp.func
def pdf(p: DiffuseParams, wi: wp.vec3, wo: wp.vec3) -> float:
    if not (wi[2] > 0.0 and wo[2] > 0.0):
        return 0.0
    return mf.INV_PI * wo[2]


@wp.func
def sample(p: DiffuseParams, wi: wp.vec3, u1: float, u2: wp.vec2) -> BsdfSample:
    bs = BsdfSample()
    if not (wi[2] > 0.0):
        return bs
    bs.wo = mf.square_to_cosine_hemisphere(u2)
    bs.pdf = mf.INV_PI * bs.wo[2]
    bs.eta = 1.0
    bs.lobe = mf.LOBE_DIFFUSE_REFLECTION
    bs.component = 0
    if bs.pdf > 0.0:
        bs.weight = p.reflectance
    return bs


# ---------------------------------------------------------------------------------------------
# smooth plastic: a Dirac coating reflection plus the attenuated diffuse base

@wp.func
def _base(diff: wp.vec3, nonlinear: int, r_int: float) -> wp.vec3:
    """Diffuse albedo after the internal-reflection series: d / (1 - R_int) (or d R_int)."""
    den = wp.vec3(1.0 - r_int)
    if nonlinear != 0:
        den = wp.vec3(1.0) - diff * r_int
    return wp.cw_div(diff, den)


@wp.func
def _plastic_prob_specular(p: PlasticParams, f_i: float) -> float:
    prob_specular = f_i * p.specular_sampling_weight
    prob_diffuse = (1.0 - f_i) * (1.0 - p.specular_sampling_weight)
    return prob_specular / (prob_specular + prob_diffuse)


@wp.func
def eval(p: PlasticParams, wi: wp.vec3, wo: wp.vec3) -> wp.vec3:  # noqa: F811
    cos_theta_i = wi[2]
    cos_theta_o = wo[2]
    if not (cos_theta_i > 0.0 and cos_theta_o > 0.0):
        return wp.vec3(0.0)
    f_i, c0, c1, c2 = mf.fresnel(cos_theta_i, p.eta)
    f_o, c3, c4, c5 = mf.fresnel(cos_theta_o, p.eta)
    inv_eta_2 = 1.0 / (p.eta * p.eta)
    diff = _base(p.diffuse_reflectance, p.nonlinear, p.fdr_int)
    return diff * (mf.INV_PI * cos_theta_o * inv_eta_2 * (1.0 - f_i) * (1.0 - f_o))


@wp.func
def pdf(p: PlasticParams, wi: wp.vec3, wo: wp.vec3) -> float:  # noqa: F811
    cos_theta_i = wi[2]
    cos_theta_o = wo[2]
    if not (cos_theta_i > 0.0 and cos_theta_o > 0.0):
        return 0.0
    f_i, c0, c1, c2 = mf.fresnel(cos_theta_i, p.eta)
    prob_diffuse = f_i * p.specular_sampling_weight
    pd = (1.0 - f_i) * (1.0 - p.specular_sampling_weight)
    prob_diffuse = pd / (prob_diffuse + pd)
    return mf.INV_PI * cos_theta_o * prob_diffuse


@wp.func
def sample(p: PlasticParams, wi: wp.vec3, u1: float, u2: wp.vec2) -> BsdfSample:  # noqa: F811
    bs = BsdfSample()
    cos_theta_i = wi[2]
    if not (cos_theta_i > 0.0):
        return bs
    f_i, c0, c1, c2 = mf.fresnel(cos_theta_i, p.eta)
    prob_specular = _plastic_prob_specular(p, f_i)
    prob_diffuse = 1.0 - prob_specular
    bs.eta = 1.0
    if u1 < prob_specular:
        bs.wo = mf.reflect_local(wi)
        bs.pdf = prob_specular
        bs.component = 0
        bs.lobe = mf.LOBE_DELTA_REFLECTION
        bs.weight = p.specular_reflectance * (f_i / bs.pdf)
    else:
        bs.wo = mf.square_to_cosine_hemisphere(u2)
        bs.pdf = prob_diffuse * mf.INV_PI * bs.wo[2]
        bs.component = 1
        bs.lobe = mf.LOBE_DIFFUSE_REFLECTION
        f_o, c3, c4, c5 = mf.fresnel(bs.wo[2], p.eta)
        inv_eta_2 = 1.0 / (p.eta * p.eta)
        diff = _base(p.diffuse_reflectance, p.nonlinear, p.fdr_int)
        bs.weight = diff * (inv_eta_2 * (1.0 - f_i) * (1.0 - f_o) / prob_diffuse)
    return bs


# ---------------------------------------------------------------------------------------------
# rough plastic: a microfacet coating (roughconductor-like lobe with dielectric Fresnel)

@wp.func
def _lerp_gather(p: RoughPlasticParams, x: float) -> float:
    """Mitsuba's lerp_gather over the transmittance table, x = cos theta in [0, 1]."""
    x = x * float(_RES - 1)
    index = wp.min(int(x), _RES - 2)
    v0 = p.external_transmittance[p.offset + index]
    v1 = p.external_transmittance[p.offset + index + 1]
    return v0 + (v1 - v0) * (x - float(index))


@wp.func
def _rp_distr(p: RoughPlasticParams) -> mf.MicrofacetDistribution:
    return mf.distribution(p.distribution, p.alpha, p.alpha, p.sample_visible)


@wp.func
def _rp_prob_specular(p: RoughPlasticParams, t_i: float) -> float:
    prob_specular = (1.0 - t_i) * p.specular_sampling_weight
    prob_diffuse = t_i * (1.0 - p.specular_sampling_weight)
    return prob_specular / (prob_specular + prob_diffuse)


@wp.func
def eval(p: RoughPlasticParams, wi: wp.vec3, wo: wp.vec3) -> wp.vec3:  # noqa: F811
    cos_theta_i = wi[2]
    cos_theta_o = wo[2]
    if not (cos_theta_i > 0.0 and cos_theta_o > 0.0):
        return wp.vec3(0.0)
    d = _rp_distr(p)
    H = wp.normalize(wo + wi)
    D = mf.eval(d, H)
    F, c0, c1, c2 = mf.fresnel(wp.dot(wi, H), p.eta)
    value = p.specular_reflectance * (F * D * mf.G(d, wi, wo, H) / (4.0 * cos_theta_i))
    t_i = _lerp_gather(p, cos_theta_i)
    t_o = _lerp_gather(p, cos_theta_o)
    diff = _base(p.diffuse_reflectance, p.nonlinear, p.internal_reflectance)
    inv_eta_2 = 1.0 / (p.eta * p.eta)
    return value + diff * (mf.INV_PI * inv_eta_2 * cos_theta_o * t_i * t_o)


@wp.func
def pdf(p: RoughPlasticParams, wi: wp.vec3, wo: wp.vec3) -> float:  # noqa: F811
    cos_theta_i = wi[2]
    cos_theta_o = wo[2]
    if not (cos_theta_i > 0.0 and cos_theta_o > 0.0):
        return 0.0
    prob_specular = _rp_prob_specular(p, _lerp_gather(p, cos_theta_i))
    prob_diffuse = 1.0 - prob_specular
    H = wp.normalize(wo + wi)
    d = _rp_distr(p)
    result = float(0.0)
    if p.sample_visible != 0:
        result = mf.eval(d, H) * mf.smith_g1(d, wi, H) / (4.0 * cos_theta_i)
    else:
        result = mf.pdf(d, wi, H) / (4.0 * wp.dot(wo, H))
    return result * prob_specular + prob_diffuse * mf.INV_PI * cos_theta_o


@wp.func
def sample(p: RoughPlasticParams, wi: wp.vec3, u1: float, u2: wp.vec2) -> BsdfSample:  # noqa: F811
    bs = BsdfSample()
    cos_theta_i = wi[2]
    if not (cos_theta_i > 0.0):
        return bs
    prob_specular = _rp_prob_specular(p, _lerp_gather(p, cos_theta_i))
    bs.eta = 1.0
    if u1 < prob_specular:
        m, m_pdf = mf.sample(_rp_distr(p), wi, u2)
        bs.wo = mf.reflect(wi, m)
        bs.component = 0
        bs.lobe = mf.LOBE_GLOSSY_REFLECTION
    else:
        bs.wo = mf.square_to_cosine_hemisphere(u2)
        bs.component = 1
        bs.lobe = mf.LOBE_DIFFUSE_REFLECTION
    bs.pdf = pdf(p, wi, bs.wo)
    if bs.pdf > 0.0:
        bs.weight = eval(p, wi, bs.wo) / bs.pdf
    return bs


# ---------------------------------------------------------------------------------------------
# host-side precomputation

def fresnel_diffuse_reflectance(eta: float) -> float:
    """Mitsuba's fresnel_diffuse_reflectance() (Egan-Hilgeman / d'Eon-Irving fits), float32."""
    f = np.float32
    eta = f(eta)
    inv_eta = f(1) / eta
    if eta < 1:
        return float(f(0.0636) * inv_eta + (eta * (eta * f(-1.4399) + f(0.7099)) + f(0.6681)))
    acc = f(-1.36881)
    for c in (4.98554, -7.80989, 6.75335, -3.4793, 0.919317):
        acc = inv_eta * acc + f(c)
    return float(acc)


def _gauss_legendre_square(res: int):
    """2D Gauss-Legendre nodes on [0, 1]^2 in dr::meshgrid order (x fastest), float32."""
    nodes, weights = np.polynomial.legendre.leggauss(res)
    nodes, weights = nodes.astype(np.float32), weights.astype(np.float32)
    nx, ny = np.tile(nodes, res), np.repeat(nodes, res)
    wx, wy = np.tile(weights, res), np.repeat(weights, res)
    half = np.float32(0.5)
    return nx * half + half, ny * half + half, wx * wy


def _integrate(dist: int, alpha: float, wi: np.ndarray, eta: float, transmit: bool) -> np.ndarray:
    """eval_transmittance / eval_reflectance of microfacet.h: per wi (3, N), sequential float32 sum."""
    f = np.float32
    res = 32 if eta > 1 else 128
    ux, uy, w = _gauss_legendre_square(res)
    n = wi.shape[1]
    wi_b = wi[:, :, None] * np.ones((1, 1, ux.size), f)         # (3, N, K)
    m = mf.np_sample_visible(dist, alpha, wi_b.reshape(3, -1), np.tile(ux, n),
                             np.tile(uy, n)).reshape(3, n, ux.size)
    dot_wi_m = wi_b[0] * m[0] + wi_b[1] * m[1] + wi_b[2] * m[2]
    F, cos_t, eta_it, eta_ti = mf.np_fresnel(dot_wi_m, eta)
    if transmit:
        wo = m * (dot_wi_m * eta_ti + cos_t)[None] - wi_b * eta_ti[None]
        smith = mf.np_smith_g1(dist, alpha, wo, m) * (f(1) - F)
        smith = np.where(wo[2] * wi_b[2] >= 0, f(0), smith)
    else:
        wo = m * (f(2) * dot_wi_m)[None] - wi_b
        smith = mf.np_smith_g1(dist, alpha, wo, m) * F
        smith = np.where((wo[2] <= 0) | (wi_b[2] <= 0), f(0), smith)
    terms = (smith * w[None, :]) * f(0.25)
    return np.cumsum(terms.astype(f), axis=1, dtype=f)[:, -1]


def roughplastic_tables(distribution: int, alpha: float, eta: float) -> tuple[np.ndarray, float]:
    """(external_transmittance[ROUGH_TRANSMITTANCE_RES], internal_reflectance) as Mitsuba's
    RoughPlastic::parameters_changed() computes them (always with visible-normal sampling)."""
    t, r = _tables(int(distribution), float(np.float32(alpha)), float(np.float32(eta)))
    return t.copy(), r


@functools.lru_cache(maxsize=256)
def _tables(distribution: int, alpha: float, eta: float) -> tuple[np.ndarray, float]:
    f = np.float32
    alpha = max(f(alpha), f(1e-4))
    step = f(1) / f(ROUGH_TRANSMITTANCE_RES - 1)
    mu = np.maximum(f(1e-6), np.arange(ROUGH_TRANSMITTANCE_RES, dtype=f) * step)
    wi = np.stack([np.sqrt(f(1) - mu * mu), np.zeros_like(mu), mu]).astype(f)
    t_ext = _integrate(distribution, alpha, wi, float(f(eta)), transmit=True)
    r = _integrate(distribution, alpha, wi, float(f(1) / f(eta)), transmit=False)
    r_int = f(np.sum((r * wi[2]).astype(f), dtype=f) / f(ROUGH_TRANSMITTANCE_RES)) * f(2)
    return t_ext.astype(f), float(r_int)
