"""Mitsuba 3's `thindielectric` (src/bsdfs/thindielectric.cpp): a thin slab whose two
interfaces reflect r' = r + t r t + t r^3 t + ... = 2r / (1 + r) in total and pass the rest
straight through (wo = -wi, Mitsuba's Null lobe), local frame, both sides.

Both lobes are Dirac, so eval and pdf vanish. The slab does not bend light, so the transport
mode changes nothing; `adjoint` is accepted only to match the other dielectrics.
"""
from __future__ import annotations

import warp as wp

from . import microfacet as mf
from .microfacet import BsdfSample


@wp.struct
class ThinDielectricParams:
    eta: float
    specular_reflectance: wp.vec3
    specular_transmittance: wp.vec3


@wp.func
def eval(p: ThinDielectricParams, wi: wp.vec3, wo: wp.vec3, adjoint: int) -> wp.vec3:
    return wp.vec3(0.0)


@wp.func
def pdf(p: ThinDielectricParams, wi: wp.vec3, wo: wp.vec3) -> float:
    return 0.0


@wp.func
def reflectance(p: ThinDielectricParams, wi: wp.vec3) -> float:
    """Total slab reflectance r' = 2r / (1 + r) with internal reflections."""
    r, ct, eta_it, eta_ti = mf.fresnel(wp.abs(wi[2]), p.eta)
    return r * (2.0 / (1.0 + r))


@wp.func
def sample(p: ThinDielectricParams, wi: wp.vec3, u1: float, u2: wp.vec2, adjoint: int) -> BsdfSample:
    bs = BsdfSample()
    r = reflectance(p, wi)
    bs.eta = 1.0
    if u1 <= r:
        bs.pdf = r
        bs.wo = mf.reflect_local(wi)
        bs.component = 0
        bs.lobe = mf.LOBE_DELTA_REFLECTION
        bs.weight = p.specular_reflectance
    else:
        bs.pdf = 1.0 - r
        bs.wo = -wi
        bs.component = 1
        bs.lobe = mf.LOBE_NULL
        bs.weight = p.specular_transmittance
    return bs
