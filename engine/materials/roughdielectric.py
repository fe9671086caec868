"""Mitsuba 3's `roughdielectric` (src/bsdfs/roughdielectric.cpp, Walter et al. 2007) and smooth
`dielectric` (dielectric.cpp), local frame, both sides of the interface.

`adjoint` picks Mitsuba's TransportMode: 0 radiance (eye paths), 1 importance (photon
tracing). Refraction compresses solid angle by eta^2; radiance carries that factor
(eta_ti^2 in sample, 1/eta^2 in eval) and importance does not, which is what makes the BSDF
non-symmetric. The pdf is the same in both modes.
"""
from __future__ import annotations

import warp as wp

from . import microfacet as mf
from .microfacet import BsdfSample


@wp.struct
class RoughDielectricParams:
    eta: float                        # int_ior / ext_ior (exterior: the side the normal faces)
    distribution: int
    alpha_u: float
    alpha_v: float
    sample_visible: int
    specular_reflectance: wp.vec3
    specular_transmittance: wp.vec3


@wp.struct
class DielectricParams:
    eta: float
    specular_reflectance: wp.vec3
    specular_transmittance: wp.vec3


@wp.func
def _distr(p: RoughDielectricParams) -> mf.MicrofacetDistribution:
    return mf.distribution(p.distribution, p.alpha_u, p.alpha_v, p.sample_visible)


@wp.func
def _sample_distr(p: RoughDielectricParams, cos_theta_i: float) -> mf.MicrofacetDistribution:
    """Walter et al.'s trick: widen the sampling roughness unless visible normals are sampled."""
    d = _distr(p)
    if p.sample_visible == 0:
        d = mf.scale_alpha(d, 1.2 - 0.2 * wp.sqrt(wp.abs(cos_theta_i)))
    return d


@wp.func
def _half_vector(p: RoughDielectricParams, wi: wp.vec3, wo: wp.vec3, eta: float, reflect: bool) -> wp.vec3:
    """Generalised half-vector, turned into the macro-surface's upper hemisphere."""
    s = float(1.0)
    if not reflect:
        s = eta
    m = wp.normalize(wi + wo * s)
    return mf.mulsign_vec(m, m[2])


@wp.func
def eval(p: RoughDielectricParams, wi: wp.vec3, wo: wp.vec3, adjoint: int) -> wp.vec3:
    cos_theta_i = wi[2]
    cos_theta_o = wo[2]
    if cos_theta_i == 0.0:   # perfectly grazing
        return wp.vec3(0.0)
    reflect = cos_theta_i * cos_theta_o > 0.0
    inv_eta_p = 1.0 / p.eta
    eta = p.eta
    inv_eta = inv_eta_p
    if not (cos_theta_i > 0.0):
        eta = inv_eta_p
        inv_eta = p.eta
    m = _half_vector(p, wi, wo, eta, reflect)
    d = _distr(p)
    D = mf.eval(d, m)
    F, ct, eta_it, eta_ti = mf.fresnel(wp.dot(wi, m), p.eta)
    Gv = mf.G(d, wi, wo, m)
    if reflect:
        return p.specular_reflectance * (F * D * Gv / (4.0 * wp.abs(cos_theta_i)))
    # 'missing term in the original paper': radiance is compressed by 1/eta^2 on refraction
    scale = inv_eta * inv_eta
    if adjoint != 0:
        scale = 1.0
    dim = wp.dot(wi, m)
    dom = wp.dot(wo, m)
    den = dim + eta * dom
    value = wp.abs((scale * (1.0 - F) * D * Gv * eta * eta * dim * dom) / (cos_theta_i * den * den))
    return p.specular_transmittance * value


@wp.func
def pdf(p: RoughDielectricParams, wi: wp.vec3, wo: wp.vec3) -> float:
    cos_theta_i = wi[2]
    cos_theta_o = wo[2]
    if cos_theta_i == 0.0:
        return 0.0
    reflect = cos_theta_i * cos_theta_o > 0.0
    eta = p.eta
    if not (cos_theta_i > 0.0):
        eta = 1.0 / p.eta
    m = _half_vector(p, wi, wo, eta, reflect)
    dim = wp.dot(wi, m)
    dom = wp.dot(wo, m)
    # the side test smith_g1() applies in eval() and sample()
    if not (dim * cos_theta_i > 0.0 and dom * cos_theta_o > 0.0):
        return 0.0
    dwh_dwo = float(0.0)
    if reflect:
        dwh_dwo = 1.0 / (4.0 * dom)
    else:
        den = dim + eta * dom
        dwh_dwo = (eta * eta * dom) / (den * den)
    sd = _sample_distr(p, cos_theta_i)
    prob = mf.pdf(sd, mf.mulsign_vec(wi, cos_theta_i), m)
    F, ct, eta_it, eta_ti = mf.fresnel(dim, p.eta)
    if reflect:
        prob = prob * F
    else:
        prob = prob * (1.0 - F)
    return prob * wp.abs(dwh_dwo)


@wp.func
def sample(p: RoughDielectricParams, wi: wp.vec3, u1: float, u2: wp.vec2, adjoint: int) -> BsdfSample:
    """Pick a microfacet normal, then reflection with probability F, else refraction."""
    bs = BsdfSample()
    cos_theta_i = wi[2]
    active = cos_theta_i != 0.0
    d = _distr(p)
    sd = _sample_distr(p, cos_theta_i)
    m, m_pdf = mf.sample(sd, mf.mulsign_vec(wi, cos_theta_i), u2)
    active = active and m_pdf != 0.0
    F, cos_theta_t, eta_it, eta_ti = mf.fresnel(wp.dot(wi, m), p.eta)
    selected_r = u1 <= F and active
    selected_t = (not selected_r) and active
    weight = wp.vec3(1.0)
    if selected_r:
        m_pdf = m_pdf * F
        bs.eta = 1.0
        bs.component = 0
        bs.lobe = mf.LOBE_GLOSSY_REFLECTION
    else:
        m_pdf = m_pdf * (1.0 - F)
        bs.eta = eta_it
        bs.component = 1
        bs.lobe = mf.LOBE_GLOSSY_TRANSMISSION
    dwh_dwo = float(0.0)
    if selected_r:
        bs.wo = mf.reflect(wi, m)
        weight = p.specular_reflectance
        dwh_dwo = 1.0 / (4.0 * wp.dot(bs.wo, m))
    if selected_t:
        bs.wo = mf.refract(wi, m, cos_theta_t, eta_ti)
        factor = eta_ti * eta_ti
        if adjoint != 0:
            factor = 1.0
        weight = p.specular_transmittance * factor
        den = wp.dot(wi, m) + bs.eta * wp.dot(bs.wo, m)
        dwh_dwo = (bs.eta * bs.eta * wp.dot(bs.wo, m)) / (den * den)
    if p.sample_visible != 0:
        weight = weight * mf.smith_g1(d, bs.wo, m)
    else:
        # Mitsuba keeps D / D_sampling out of this weight (exact only without the widening)
        weight = weight * (mf.G(d, wi, bs.wo, m) * wp.dot(wi, m) / (cos_theta_i * m[2]))
    bs.pdf = m_pdf * wp.abs(dwh_dwo)
    if active:
        bs.weight = weight
    return bs


# smooth dielectric: two Dirac lobes

@wp.func
def eval(p: DielectricParams, wi: wp.vec3, wo: wp.vec3, adjoint: int) -> wp.vec3:  # noqa: F811
    return wp.vec3(0.0)


@wp.func
def pdf(p: DielectricParams, wi: wp.vec3, wo: wp.vec3) -> float:  # noqa: F811
    return 0.0


@wp.func
def sample(p: DielectricParams, wi: wp.vec3, u1: float, u2: wp.vec2, adjoint: int) -> BsdfSample:  # noqa: F811
    bs = BsdfSample()
    cos_theta_i = wi[2]
    r_i, cos_theta_t, eta_it, eta_ti = mf.fresnel(cos_theta_i, p.eta)
    if u1 <= r_i:
        bs.pdf = r_i
        bs.component = 0
        bs.lobe = mf.LOBE_DELTA_REFLECTION
        bs.wo = mf.reflect_local(wi)
        bs.eta = 1.0
        bs.weight = p.specular_reflectance
    else:
        bs.pdf = 1.0 - r_i
        bs.component = 1
        bs.lobe = mf.LOBE_DELTA_TRANSMISSION
        bs.wo = mf.refract_local(wi, cos_theta_t, eta_ti)
        bs.eta = eta_it
        factor = eta_ti
        if adjoint != 0:
            factor = 1.0
        bs.weight = p.specular_transmittance * (factor * factor)
    return bs
