"""Mitsuba 3's `principled` BSDF (src/bsdfs/principled.cpp and principledhelpers.h, after
Burley's Disney BRDF 2012 / BSDF 2015) with constant parameters, local frame, both sides.

Lobes (Mitsuba's component numbers): 0 diffuse (Burley's diffuse with retro-reflection,
lerped towards the Hanrahan-Krueger fake subsurface by `flatness`, plus the sheen), 1 the
clearcoat (GTR1 normals, Schlick Fresnel with F0 = 0.04, separable Smith GGX with alpha 0.25),
2 the main specular transmission and 3 the main specular reflection (one anisotropic GGX
distribution, visible-normal sampling; the reflection's Fresnel blends the true dielectric
Fresnel with Schlick's metallic and tinted terms, principled_fresnel()). The lobe is picked
by sample1 against the same un-normalised probabilities as Mitsuba's (Fresnel-weighted
specular probabilities at the sampled normal, clearcoat 1/4 of its weight, the sampling
rates), then pdf() / eval() of the chosen direction give the sample's density and weight,
exactly as Mitsuba's sample() does.

Mitsuba switches lobes on when their parameter is given (`m_has_*`, get_flag()); for
constants that is the same as the value being non-zero, which is what is tested here. Every
parameter but spec_trans, eta and the sampling rates may be a texture (engine/materials/params.py
gathers its value at the hit into PrincipledParams): a lobe whose textured weight is 0 at a
hit then gets no sampling probability there (clearcoat: as Mitsuba's, whose probability is the
weight's value; the others weigh nothing in the sampling).

`adjoint` = 1 (importance transport) drops the transmission's 1/eta^2 radiance scale, as
Mitsuba's TransportMode::Importance does; everything else is the same in both modes.
"""
from __future__ import annotations

import warp as wp

from . import microfacet as mf
from .microfacet import BsdfSample

_GGX = wp.constant(mf.GGX)


@wp.struct
class PrincipledParams:
    base_color: wp.vec3
    roughness: float
    anisotropic: float
    metallic: float
    spec_trans: float
    spec_tint: float
    sheen: float
    sheen_tint: float
    flatness: float
    clearcoat: float
    clearcoat_gloss: float
    eta: float                    # int_ior / ext_ior (from `specular` if that was given)
    spec_srate: float             # main_specular_sampling_rate
    clearcoat_srate: float        # clearcoat_sampling_rate
    diff_refl_srate: float        # diffuse_reflectance_sampling_rate


# host: the order of the parameters in the table's flat float block (engine/materials/table.py)
FIELDS = ("base_color", "roughness", "anisotropic", "metallic", "spec_trans", "spec_tint", "sheen", "sheen_tint",
          "flatness", "clearcoat", "clearcoat_gloss", "eta", "main_specular_sampling_rate",
          "clearcoat_sampling_rate", "diffuse_reflectance_sampling_rate")
SIZE = len(FIELDS) + 2    # base_color takes three floats


# ---------------------------------------------------------------------------------------------
# principledhelpers.h

@wp.func
def lerp(a: float, b: float, t: float) -> float:
    """dr::lerp(a, b, t) = fmadd(b, t, fnmadd(a, t, a))."""
    return b * t + (a - a * t)


@wp.func
def lerp3(a: wp.vec3, b: wp.vec3, t: float) -> wp.vec3:
    return b * t + (a - a * t)


@wp.func
def luminance(c: wp.vec3) -> float:
    return c[0] * 0.212671 + c[1] * 0.715160 + c[2] * 0.072169


@wp.func
def schlick_weight(cos_i: float) -> float:
    m = wp.clamp(1.0 - cos_i, 0.0, 1.0)
    m2 = m * m
    return m2 * m2 * m


@wp.func
def _schlick_cos(cos_theta_i: float, eta: float) -> float:
    """The cosine calc_schlick() weighs: the incident one, or the transmitted one for eta < 1."""
    rcp_eta = 1.0 / eta
    eta_it = eta
    eta_ti = rcp_eta
    if not (cos_theta_i >= 0.0):
        eta_it = rcp_eta
        eta_ti = eta
    cos_theta_t_sqr = 1.0 - (1.0 - cos_theta_i * cos_theta_i) * (eta_ti * eta_ti)
    if eta_it > 1.0:
        return schlick_weight(wp.abs(cos_theta_i))
    return schlick_weight(mf.safe_sqrt(cos_theta_t_sqr))


@wp.func
def calc_schlick(r0: float, cos_theta_i: float, eta: float) -> float:
    """Schlick's F = R0 + (1 - R0)(1 - cos)^5 (the transmitted angle's cosine for eta < 1)."""
    return lerp(_schlick_cos(cos_theta_i, eta), 1.0, r0)


@wp.func
def calc_schlick(r0: wp.vec3, cos_theta_i: float, eta: float) -> wp.vec3:  # noqa: F811
    w = _schlick_cos(cos_theta_i, eta)
    return wp.vec3(lerp(w, 1.0, r0[0]), lerp(w, 1.0, r0[1]), lerp(w, 1.0, r0[2]))


@wp.func
def schlick_r0_eta(eta: float) -> float:
    x = (eta - 1.0) / (eta + 1.0)
    return x * x


@wp.func
def mac_mic_compatibility(m: wp.vec3, wi: wp.vec3, wo: wp.vec3, cos_theta_i: float, reflection: bool) -> bool:
    """Macro and micro surface agree: wi (and wo) on m's side (wo on the other for refraction)."""
    ms = mf.mulsign_vec(m, cos_theta_i)
    if reflection:
        return wp.dot(wi, ms) > 0.0 and wp.dot(wo, ms) > 0.0
    return wp.dot(wi, ms) > 0.0 and wp.dot(wo, -ms) > 0.0


@wp.func
def principled_fresnel(f_dielectric: float, metallic: float, spec_tint: float, base_color: wp.vec3, lum: float,
                       cos_theta_i: float, front_side: bool, bsdf: float, eta: float) -> wp.vec3:
    """Dielectric Fresnel blended with Schlick's metallic and tinted terms on the front side;
    the plain dielectric Fresnel (times the transmission weight) on the back side."""
    eta_it = eta
    if not (cos_theta_i >= 0.0):
        eta_it = 1.0 / eta
    f_schlick = wp.vec3(0.0)
    if metallic != 0.0:
        f_schlick = f_schlick + metallic * calc_schlick(base_color, cos_theta_i, eta)
    if spec_tint != 0.0:
        c_tint = wp.vec3(1.0)
        if lum > 0.0:
            c_tint = base_color / lum
        f0_spec_tint = c_tint * schlick_r0_eta(eta_it)
        f_schlick = f_schlick + (1.0 - metallic) * spec_tint * calc_schlick(f0_spec_tint, cos_theta_i, eta)
    if front_side:
        return wp.vec3((1.0 - metallic) * (1.0 - spec_tint) * f_dielectric) + f_schlick
    return wp.vec3(bsdf * f_dielectric)


@wp.func
def gtr1_eval(alpha: float, m: wp.vec3) -> float:
    cos_theta = m[2]
    cos_theta2 = cos_theta * cos_theta
    alpha2 = alpha * alpha
    result = (alpha2 - 1.0) / (wp.pi * wp.log(alpha2) * (1.0 + (alpha2 - 1.0) * cos_theta2))
    if result * cos_theta > 1e-20:
        return result
    return 0.0


@wp.func
def gtr1_pdf(alpha: float, m: wp.vec3) -> float:
    if m[2] < 0.0:
        return 0.0
    return m[2] * gtr1_eval(alpha, m)


@wp.func
def gtr1_sample(alpha: float, u: wp.vec2) -> wp.vec3:
    phi = (2.0 * wp.pi) * u[0]
    sin_phi = wp.sin(phi)
    cos_phi = wp.cos(phi)
    alpha2 = alpha * alpha
    cos_theta2 = (1.0 - wp.pow(alpha2, 1.0 - u[1])) / (1.0 - alpha2)
    sin_theta = wp.sqrt(wp.max(0.0, 1.0 - cos_theta2))
    cos_theta = wp.sqrt(wp.max(0.0, cos_theta2))
    return wp.vec3(cos_phi * sin_theta, sin_phi * sin_theta, cos_theta)


@wp.func
def smith_ggx1(v: wp.vec3, wh: wp.vec3, alpha: float) -> float:
    alpha_2 = alpha * alpha
    cos_theta = wp.abs(v[2])
    cos_theta_2 = cos_theta * cos_theta
    tan_theta_2 = (1.0 - cos_theta_2) / cos_theta_2
    result = 2.0 * (1.0 / (1.0 + wp.sqrt(1.0 + alpha_2 * tan_theta_2)))
    if v[2] == 1.0:
        result = 1.0
    if wp.dot(v, wh) * v[2] <= 0.0:
        result = 0.0
    return result


@wp.func
def _spec_distr(p: PrincipledParams) -> mf.MicrofacetDistribution:
    """calc_dist_params(): alpha = roughness^2 (at least 0.001), stretched by the anisotropy."""
    r2 = p.roughness * p.roughness
    ax = wp.max(0.001, r2)
    ay = ax
    if p.anisotropic != 0.0:
        aspect = wp.sqrt(1.0 - 0.9 * p.anisotropic)
        ax = wp.max(0.001, r2 / aspect)
        ay = wp.max(0.001, r2 * aspect)
    return mf.distribution(_GGX, ax, ay, 1)


@wp.func
def _clearcoat_alpha(p: PrincipledParams) -> float:
    """Clearcoat roughness mapped from 0.1 (gloss 0) to 0.001 (gloss 1)."""
    return lerp(0.1, 0.001, p.clearcoat_gloss)


# ---------------------------------------------------------------------------------------------
# the BSDF

@wp.func
def eval(p: PrincipledParams, wi: wp.vec3, wo: wp.vec3, adjoint: int) -> wp.vec3:
    cos_theta_i = wi[2]
    if cos_theta_i == 0.0:   # perfectly grazing
        return wp.vec3(0.0)
    metallic = p.metallic
    brdf = (1.0 - metallic) * (1.0 - p.spec_trans)
    bsdf = (1.0 - metallic) * p.spec_trans
    cos_theta_o = wo[2]
    reflect = cos_theta_i * cos_theta_o > 0.0
    refract = cos_theta_i * cos_theta_o < 0.0
    front_side = cos_theta_i > 0.0
    inv_eta = 1.0 / p.eta
    eta_path = p.eta
    inv_eta_path = inv_eta
    if not front_side:
        eta_path = inv_eta
        inv_eta_path = p.eta
    d = _spec_distr(p)
    s = eta_path
    if reflect:
        s = 1.0
    wh = wp.normalize(wi + wo * s)
    wh = mf.mulsign_vec(wh, wh[2])   # the halfway vector points out of the object
    dot_wi_h = wp.dot(wi, wh)
    F, cos_theta_t, eta_it, eta_ti = mf.fresnel(dot_wi_h, p.eta)
    reflection_ok = mac_mic_compatibility(wh, wi, wo, cos_theta_i, True)
    refraction_ok = mac_mic_compatibility(wh, wi, wo, cos_theta_i, False)
    spec_reflect_active = reflect and reflection_ok and F > 0.0
    clearcoat_active = p.clearcoat > 0.0 and reflect and reflection_ok and front_side
    spec_trans_active = p.spec_trans != 0.0 and bsdf > 0.0 and refract and refraction_ok and F < 1.0
    diffuse_active = brdf > 0.0 and reflect and front_side
    sheen_active = p.sheen > 0.0 and reflect and (1.0 - metallic > 0.0) and front_side
    D = mf.eval(d, wh)
    G = mf.G(d, wi, wo, wh)
    value = wp.vec3(0.0)
    if spec_reflect_active:
        lum = float(1.0)
        if p.spec_tint != 0.0:
            lum = luminance(p.base_color)
        f_principled = principled_fresnel(F, metallic, p.spec_tint, p.base_color, lum, dot_wi_h, front_side, bsdf,
                                          p.eta)
        value = value + f_principled * D * G / (4.0 * wp.abs(cos_theta_i))
    if spec_trans_active:
        # the solid-angle compression of radiance (not of importance)
        scale = inv_eta_path * inv_eta_path
        if adjoint != 0:
            scale = 1.0
        dot_wo_h = wp.dot(wo, wh)
        den = dot_wi_h + eta_path * dot_wo_h
        t = wp.abs((scale * (1.0 - F) * D * G * eta_path * eta_path * dot_wi_h * dot_wo_h)
                   / (cos_theta_i * (den * den)))
        bc = p.base_color
        value = value + wp.vec3(wp.sqrt(bc[0]), wp.sqrt(bc[1]), wp.sqrt(bc[2])) * bsdf * t
    if clearcoat_active:
        fcc = calc_schlick(0.04, dot_wi_h, p.eta)
        dcc = gtr1_eval(_clearcoat_alpha(p), wh)
        gcc = smith_ggx1(wi, wh, 0.25) * smith_ggx1(wo, wh, 0.25)
        value = value + wp.vec3((p.clearcoat * 0.25) * fcc * dcc * gcc * wp.abs(cos_theta_o))
    if diffuse_active:
        fo = schlick_weight(wp.abs(cos_theta_o))
        fi = schlick_weight(wp.abs(cos_theta_i))
        f_diff = (1.0 - 0.5 * fi) * (1.0 - 0.5 * fo)
        cos_theta_d = wp.dot(wh, wo)
        rr = 2.0 * p.roughness * (cos_theta_d * cos_theta_d)
        f_retro = rr * (fo + fi + fo * fi * (rr - 1.0))
        lobe = f_diff + f_retro
        if p.flatness != 0.0:
            # Hanrahan-Krueger fake subsurface: Fss90 flattens the retro-reflection by roughness
            fss90 = rr / 2.0
            fss = lerp(1.0, fss90, fo) * lerp(1.0, fss90, fi)
            f_ss = 1.25 * (fss * (1.0 / (wp.abs(cos_theta_o) + wp.abs(cos_theta_i)) - 0.5) + 0.5)
            lobe = lerp(f_diff + f_retro, f_ss, p.flatness)
        value = value + (brdf * wp.abs(cos_theta_o)) * p.base_color * mf.INV_PI * lobe
        # the sheen (evaluated inside the diffuse branch, as in Mitsuba: none without a diffuse lobe)
        if sheen_active:
            fd = schlick_weight(wp.abs(cos_theta_d))
            if p.sheen_tint != 0.0:
                lum_s = luminance(p.base_color)
                c_tint = wp.vec3(1.0)
                if lum_s > 0.0:
                    c_tint = p.base_color / lum_s
                c_sheen = lerp3(wp.vec3(1.0), c_tint, p.sheen_tint)
                value = value + p.sheen * (1.0 - metallic) * fd * c_sheen * wp.abs(cos_theta_o)
            else:
                value = value + wp.vec3(p.sheen * (1.0 - metallic) * fd * wp.abs(cos_theta_o))
    return value


@wp.func
def pdf(p: PrincipledParams, wi: wp.vec3, wo: wp.vec3) -> float:
    cos_theta_i = wi[2]
    if cos_theta_i == 0.0:
        return 0.0
    metallic = p.metallic
    brdf = (1.0 - metallic) * (1.0 - p.spec_trans)
    bsdf = (1.0 - metallic) * p.spec_trans
    front_side = cos_theta_i > 0.0
    eta_path = p.eta
    if not front_side:
        eta_path = 1.0 / p.eta
    cos_theta_o = wo[2]
    reflect = cos_theta_i * cos_theta_o > 0.0
    refract = cos_theta_i * cos_theta_o < 0.0
    s = eta_path
    if reflect:
        s = 1.0
    wh = wp.normalize(wi + wo * s)
    wh = mf.mulsign_vec(wh, wh[2])
    d = _spec_distr(p)
    F, cos_theta_t, eta_it, eta_ti = mf.fresnel(wp.dot(wi, wh), p.eta)
    has_spec_trans = p.spec_trans != 0.0
    has_clearcoat = p.clearcoat != 0.0
    prob_spec_reflect = F
    prob_spec_trans = float(0.0)
    prob_clearcoat = float(0.0)
    prob_diffuse = float(0.0)
    if front_side:
        prob_spec_reflect = p.spec_srate * (1.0 - bsdf * (1.0 - F))
        prob_diffuse = brdf * p.diff_refl_srate
    if has_spec_trans:
        prob_spec_trans = 1.0 - F
        if front_side:
            prob_spec_trans = p.spec_srate * bsdf * (1.0 - F)
    if has_clearcoat and front_side:
        prob_clearcoat = 0.25 * p.clearcoat * p.clearcoat_srate
    rcp_tot_prob = 1.0 / (prob_spec_reflect + prob_spec_trans + prob_clearcoat + prob_diffuse)
    prob_spec_reflect = prob_spec_reflect * rcp_tot_prob
    prob_spec_trans = prob_spec_trans * rcp_tot_prob
    prob_clearcoat = prob_clearcoat * rcp_tot_prob
    prob_diffuse = prob_diffuse * rcp_tot_prob
    dot_wi_h = wp.dot(wi, wh)
    dot_wo_h = wp.dot(wo, wh)
    dwh_dwo_abs = float(0.0)
    if has_spec_trans and not reflect:
        den = dot_wi_h + eta_path * dot_wo_h
        dwh_dwo_abs = wp.abs((eta_path * eta_path * dot_wo_h) / (den * den))
    else:
        dwh_dwo_abs = wp.abs(1.0 / (4.0 * dot_wo_h))
    result = float(0.0)
    reflect_ok = mac_mic_compatibility(wh, wi, wo, cos_theta_i, True) and reflect
    wi_up = mf.mulsign_vec(wi, cos_theta_i)
    if reflect_ok:
        result = result + prob_spec_reflect * mf.pdf(d, wi_up, wh) * dwh_dwo_abs
    if reflect:
        result = result + prob_diffuse * (mf.INV_PI * cos_theta_o)
    if has_spec_trans:
        if mac_mic_compatibility(wh, wi, wo, cos_theta_i, False) and refract:
            result = result + prob_spec_trans * mf.pdf(d, wi_up, wh) * dwh_dwo_abs
    if has_clearcoat:
        if reflect_ok:
            result = result + prob_clearcoat * gtr1_pdf(_clearcoat_alpha(p), wh) * dwh_dwo_abs
    return result


@wp.func
def sample(p: PrincipledParams, wi: wp.vec3, u1: float, u2: wp.vec2, adjoint: int) -> BsdfSample:
    bs = BsdfSample()
    cos_theta_i = wi[2]
    if cos_theta_i == 0.0:   # perfectly grazing
        return bs
    metallic = p.metallic
    has_spec_trans = p.spec_trans != 0.0
    has_clearcoat = p.clearcoat != 0.0
    brdf = (1.0 - metallic) * (1.0 - p.spec_trans)
    bsdf = float(0.0)
    if has_spec_trans:
        bsdf = (1.0 - metallic) * p.spec_trans
    front_side = cos_theta_i > 0.0
    d = _spec_distr(p)
    m_spec, m_pdf = mf.sample(d, mf.mulsign_vec(wi, cos_theta_i), u2)
    F, cos_theta_t, eta_it, eta_ti = mf.fresnel(wp.dot(wi, m_spec), p.eta)
    # without a transmission lobe there is nothing to sample from inside
    active = front_side or bsdf > 0.0
    prob_spec_reflect = F
    prob_spec_trans = float(0.0)
    prob_clearcoat = float(0.0)
    prob_diffuse = float(0.0)
    if front_side:
        prob_spec_reflect = p.spec_srate * (1.0 - bsdf * (1.0 - F))
        prob_diffuse = brdf * p.diff_refl_srate
    if has_spec_trans:
        prob_spec_trans = 1.0 - F
        if front_side:
            prob_spec_trans = p.spec_srate * bsdf * (1.0 - F)
    if has_clearcoat and front_side:
        prob_clearcoat = 0.25 * p.clearcoat * p.clearcoat_srate
    rcp_tot_prob = 1.0 / (prob_spec_reflect + prob_spec_trans + prob_clearcoat + prob_diffuse)
    prob_spec_trans = prob_spec_trans * rcp_tot_prob
    prob_clearcoat = prob_clearcoat * rcp_tot_prob
    prob_diffuse = prob_diffuse * rcp_tot_prob
    curr_prob = float(0.0)
    sample_diffuse = active and u1 < prob_diffuse
    curr_prob = curr_prob + prob_diffuse
    sample_clearcoat = has_clearcoat and active and u1 >= curr_prob and u1 < curr_prob + prob_clearcoat
    curr_prob = curr_prob + prob_clearcoat
    sample_spec_trans = has_spec_trans and active and u1 >= curr_prob and u1 < curr_prob + prob_spec_trans
    curr_prob = curr_prob + prob_spec_trans
    sample_spec_reflect = active and u1 >= curr_prob
    bs.eta = 1.0
    if sample_spec_reflect:
        wo = mf.reflect(wi, m_spec)
        bs.wo = wo
        bs.component = 3
        bs.lobe = mf.LOBE_GLOSSY_REFLECTION
        active = active and mac_mic_compatibility(m_spec, wi, wo, cos_theta_i, True) and cos_theta_i * wo[2] > 0.0
    if sample_spec_trans:
        wo = mf.refract(wi, m_spec, cos_theta_t, eta_ti)
        bs.wo = wo
        bs.component = 2
        bs.lobe = mf.LOBE_GLOSSY_TRANSMISSION
        bs.eta = eta_it
        active = active and mac_mic_compatibility(m_spec, wi, wo, cos_theta_i, False) and cos_theta_i * wo[2] < 0.0
    if sample_clearcoat:
        m_cc = gtr1_sample(_clearcoat_alpha(p), u2)
        wo = mf.reflect(wi, m_cc)
        bs.wo = wo
        bs.component = 1
        bs.lobe = mf.LOBE_GLOSSY_REFLECTION
        active = active and mac_mic_compatibility(m_cc, wi, wo, cos_theta_i, True) and cos_theta_i * wo[2] > 0.0
    if sample_diffuse:
        wo = mf.square_to_cosine_hemisphere(u2)
        bs.wo = wo
        bs.component = 0
        bs.lobe = mf.LOBE_DIFFUSE_REFLECTION
        active = active and cos_theta_i * wo[2] > 0.0
    if active:
        bs.pdf = pdf(p, wi, bs.wo)
    if active and bs.pdf > 0.0:
        bs.weight = eval(p, wi, bs.wo, adjoint) / bs.pdf
    return bs
