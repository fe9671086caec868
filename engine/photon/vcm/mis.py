"""The MIS quantities of vertex connection and merging: the recursive dVCM, dVC, dVM of
Georgiev's technical report ("Implementing vertex connection and merging", 2012, eqs. 31-38)
with SmallVCM's structure, and the weight of each technique from them (kernels.py's docstring
says how the estimators use them); Russian roulette's survival probability beside them."""
from __future__ import annotations

import warp as wp


@wp.func
def mis(x: float, power: int) -> float:
    if power != 0:
        return x * x
    return x


@wp.func
def max3(v: wp.vec3) -> float:
    return wp.max(v[0], wp.max(v[1], v[2]))


# The MIS quantities m = (dVCM, dVC, dVM) of a subpath vertex and each technique's weight
# (Georgiev 2012's technical report, eqs. 31-38 and 40-49; SmallVCM's names). Every weight is
# 1 / (the technique's own (n p)^mis plus the others'), each term a ratio carried by m.

@wp.func
def mis_emit(direct_pdf: float, emission_pdf: float, cos_light: float, finite: int, delta: int,
             hit_weight: float, power: int) -> wp.vec3:
    """A light subpath's start (eqs. 31-33): delta lights have no connection to their vertex.
    dVC here stands for the camera subpath finding this light (a technique of every estimator);
    hit_weight = mis(1 / eta_VCM) scales it against merging, 0 without merging. (SmallVCM scales
    it by the connections' factor, which leaves it out of bpm's merge weights: their sum with
    the light hit's weight then exceeds one.)"""
    d_vc = float(0.0)
    if delta == 0:
        used_cos = cos_light
        if finite == 0:
            used_cos = 1.0
        d_vc = mis(used_cos / emission_pdf, power)
    return wp.vec3(mis(direct_pdf / emission_pdf, power), d_vc, d_vc * hit_weight)


@wp.func
def mis_camera_start(n_light: float, spp: int, camera_pdf: float, power: int) -> wp.vec3:
    """A camera subpath's start: light tracing's N_L samples against the pixel's spp."""
    return wp.vec3(mis(n_light / (float(spp) * camera_pdf), power), 0.0, 0.0)


@wp.func
def mis_arrive(m: wp.vec3, dist2: float, cos_in: float, power: int) -> wp.vec3:
    """At the next vertex (dist2 1: an infinite light's first segment, whose density stays per
    solid angle)."""
    c = mis(cos_in, power)
    return wp.vec3(m[0] * mis(dist2, power) / c, m[1] / c, m[2] / c)


@wp.func
def mis_scatter(m: wp.vec3, cos_out: float, pdf: float, pdf_rev: float, delta: bool, use_vc: int, vm_weight: float,
                vc_weight: float, power: int) -> wp.vec3:
    """After scattering with density pdf (pdf_rev: the reverse direction's; eqs. 34-36). A Dirac
    lobe: no connection or merge there, its probability cancelling in both directions."""
    if delta:
        return wp.vec3(0.0, m[1] * mis(cos_out, power), m[2] * mis(cos_out, power))
    g = mis(cos_out / pdf, power)
    return wp.vec3(mis(1.0 / pdf, power), g * (m[1] * mis(pdf_rev, power) + float(use_vc) * m[0] + vm_weight),
                   g * (m[2] * mis(pdf_rev, power) + m[0] * vc_weight + 1.0))


@wp.func
def weight_hit(m: wp.vec3, direct_pdf: float, emission_pdf: float, use_vc: int, power: int) -> float:
    """A camera subpath that finds a light (densities with the light's choice)."""
    return 1.0 / (1.0 + float(use_vc) * mis(direct_pdf, power) * m[0] + mis(emission_pdf, power) * m[1])


@wp.func
def weight_nee(m: wp.vec3, pdf_dir: float, pdf_rev: float, direct_pdf: float, emission_ratio: float,
               vm_weight: float, power: int) -> float:
    """Next-event estimation: direct_pdf with the light's choice; emission_ratio = emission pdf x
    cos at the receiver / (direct pdf x cos at the light); pdf_dir 0 for a delta light."""
    w_light = mis(pdf_dir / direct_pdf, power)
    w_camera = mis(emission_ratio, power) * (vm_weight + m[0] + m[1] * mis(pdf_rev, power))
    return 1.0 / (w_light + 1.0 + w_camera)


@wp.func
def weight_connect(ml: wp.vec3, mc: wp.vec3, cam_pdf_a: float, light_pdf_a: float, pl_rev: float, pc_rev: float,
                   vm_weight: float, power: int) -> float:
    """A light vertex connected to a camera vertex: cam_pdf_a / light_pdf_a the area densities of
    each side sampling the other's vertex."""
    w_light = mis(cam_pdf_a, power) * (vm_weight + ml[0] + ml[1] * mis(pl_rev, power))
    w_camera = mis(light_pdf_a, power) * (vm_weight + mc[0] + mc[1] * mis(pc_rev, power))
    return 1.0 / (w_light + 1.0 + w_camera)


@wp.func
def weight_merge(ml: wp.vec3, mc: wp.vec3, pc_dir: float, pc_rev: float, vc_weight: float, power: int) -> float:
    """A light vertex merged at a camera vertex: pc_dir / pc_rev the camera BSDF's densities
    towards the light vertex's predecessor and back."""
    w_light = ml[0] * vc_weight + ml[2] * mis(pc_dir, power)
    w_camera = mc[0] * vc_weight + mc[2] * mis(pc_rev, power)
    return 1.0 / (w_light + 1.0 + w_camera)


@wp.func
def weight_camera(m: wp.vec3, camera_ratio: float, pdf_rev: float, vm_weight: float, power: int) -> float:
    """Light tracing: a light vertex connected to the camera; camera_ratio = spp x the camera's
    area density at the vertex / N_L."""
    return 1.0 / (mis(camera_ratio, power) * (vm_weight + m[0] + m[1] * mis(pdf_rev, power)) + 1.0)


@wp.func
def survival(weight: wp.vec3, length: int, rr_depth: int, u: float) -> float:
    """Russian roulette from rr_depth segments on, by the sample's weight: the survival
    probability, 0 where the path ends (1 before rr_depth)."""
    if length < rr_depth:
        return 1.0
    q = wp.min(max3(weight), 0.95)
    if u >= q:
        return 0.0
    return q
