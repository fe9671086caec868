"""Mitsuba 3's `roughconductor` (src/bsdfs/roughconductor.cpp) and smooth `conductor`
(conductor.cpp), radiance mode, local frame. A conductor reflects identically in both
transport modes, so there is no `adjoint` parameter here.

eval returns f * |cos theta_o| (Mitsuba's bsdf.eval); sample's weight is value / pdf as
Mitsuba's sample() returns it. Both are one-sided: zero for wi below the surface.
"""
from __future__ import annotations

import warp as wp

from . import microfacet as mf
from .microfacet import BsdfSample


@wp.struct
class RoughConductorParams:
    eta: wp.vec3                    # complex IOR, real part (RGB)
    k: wp.vec3                      # complex IOR, imaginary part (RGB)
    specular_reflectance: wp.vec3
    distribution: int               # mf.BECKMANN / mf.GGX
    alpha_u: float
    alpha_v: float
    sample_visible: int


@wp.struct
class ConductorParams:
    eta: wp.vec3
    k: wp.vec3
    specular_reflectance: wp.vec3


@wp.func
def _distr(p: RoughConductorParams) -> mf.MicrofacetDistribution:
    return mf.distribution(p.distribution, p.alpha_u, p.alpha_v, p.sample_visible)


@wp.func
def eval(p: RoughConductorParams, wi: wp.vec3, wo: wp.vec3) -> wp.vec3:
    """Torrance-Sparrow reflection F D G / (4 cos theta_i) (Walter et al. 2007)."""
    cos_theta_i = wi[2]
    cos_theta_o = wo[2]
    if not (cos_theta_i > 0.0 and cos_theta_o > 0.0):
        return wp.vec3(0.0)
    H = wp.normalize(wo + wi)
    d = _distr(p)
    D = mf.eval(d, H)
    if D == 0.0:
        return wp.vec3(0.0)
    result = D * mf.G(d, wi, wo, H) / (4.0 * cos_theta_i)
    F = mf.fresnel_conductor(wp.dot(wi, H), p.eta, p.k)
    return wp.cw_mul(F, p.specular_reflectance) * result


@wp.func
def pdf(p: RoughConductorParams, wi: wp.vec3, wo: wp.vec3) -> float:
    cos_theta_i = wi[2]
    cos_theta_o = wo[2]
    m = wp.normalize(wo + wi)
    # the side test smith_g1() applies in eval() and sample(), replicated for the density
    if not (cos_theta_i > 0.0 and cos_theta_o > 0.0 and wp.dot(wi, m) > 0.0 and wp.dot(wo, m) > 0.0):
        return 0.0
    d = _distr(p)
    if p.sample_visible != 0:
        return mf.eval(d, m) * mf.smith_g1(d, wi, m) / (4.0 * cos_theta_i)
    return mf.pdf(d, wi, m) / (4.0 * wp.dot(wo, m))


@wp.func
def sample(p: RoughConductorParams, wi: wp.vec3, u1: float, u2: wp.vec2) -> BsdfSample:
    bs = BsdfSample()
    cos_theta_i = wi[2]
    if not (cos_theta_i > 0.0):
        return bs
    d = _distr(p)
    m, m_pdf = mf.sample(d, wi, u2)
    bs.wo = mf.reflect(wi, m)
    bs.eta = 1.0
    bs.component = 0
    bs.lobe = mf.LOBE_GLOSSY_REFLECTION
    active = m_pdf != 0.0 and bs.wo[2] > 0.0
    weight = float(0.0)
    if p.sample_visible != 0:
        weight = mf.smith_g1(d, bs.wo, m)
    else:
        weight = mf.G(d, wi, bs.wo, m) * wp.dot(wi, m) / (cos_theta_i * m[2])
    # Jacobian of the half-direction mapping
    bs.pdf = m_pdf / (4.0 * wp.dot(bs.wo, m))
    if active:
        F = mf.fresnel_conductor(wp.dot(wi, m), p.eta, p.k)
        bs.weight = wp.cw_mul(F, p.specular_reflectance) * weight
    return bs


# smooth conductor: a single Dirac lobe, so eval and pdf vanish (Mitsuba's convention)

@wp.func
def eval(p: ConductorParams, wi: wp.vec3, wo: wp.vec3) -> wp.vec3:  # noqa: F811
    return wp.vec3(0.0)


@wp.func
def pdf(p: ConductorParams, wi: wp.vec3, wo: wp.vec3) -> float:  # noqa: F811
    return 0.0


@wp.func
def sample(p: ConductorParams, wi: wp.vec3, u1: float, u2: wp.vec2) -> BsdfSample:  # noqa: F811
    bs = BsdfSample()
    cos_theta_i = wi[2]
    if not (cos_theta_i > 0.0):
        return bs
    bs.component = 0
    bs.lobe = mf.LOBE_DELTA_REFLECTION
    bs.wo = mf.reflect_local(wi)
    bs.eta = 1.0
    bs.pdf = 1.0
    bs.weight = wp.cw_mul(p.specular_reflectance, mf.fresnel_conductor(cos_theta_i, p.eta, p.k))
    return bs
