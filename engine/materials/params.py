"""The device's BSDF table and one material's parameters gathered from it, with the
parameters that are textures looked up at the hit.

`BsdfTable` holds every material's parameters in columns (engine/materials/table.py packs it);
`gatherers(textured)` gives, per BSDF kind, the function that reads material `mat` into that
kind's parameter struct at texture coordinates `uv`. A parameter may be a texture (a bitmap or
a checkerboard, as Mitsuba's: engine/texture_lookup.py): `tex_slot` holds, per material and
slot (TEX_*), the index of its texture in the table's own texture table (-1: the constant),
and the gatherer looks it up at uv, as pbrt-v4's materials evaluate their textures at a hit
before building the BSDF. Compiled with textured = False (a scene without textured
parameters), the gatherers ignore uv and read the constants alone: those kernels are what
they were.

The slots: a diffuse reflectance (diffuse, plastic, roughplastic) or principled's base_color;
specular_reflectance; specular_transmittance; alpha_u (alpha; principled's roughness) and
alpha_v (alpha); blendbsdf's weight; principled's metallic and its other float parameters but
spec_trans (which decides whether the material transmits, a flag of the whole material). A float parameter's texture holds
grey texels (the luminance Mitsuba's eval_1 reads). A blend's nested BSDFs are rows of their
own, with slots of their own.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import warp as wp

from ..texture_lookup import texel_lookup
from . import plastic as pl
from . import principled as pr
from . import roughconductor as rc
from . import roughdielectric as rd
from . import thindielectric as td

TEX_REFLECTANCE, TEX_SPECULAR, TEX_TRANSMITTANCE, TEX_ALPHA_U, TEX_ALPHA_V, TEX_WEIGHT, TEX_METALLIC = range(7)
# principled's other float parameters, in principled.FIELDS order
TEX_ANISOTROPIC, TEX_SPEC_TINT, TEX_SHEEN, TEX_SHEEN_TINT, TEX_FLATNESS, TEX_CLEARCOAT, TEX_CLEARCOAT_GLOSS = range(7, 14)
TEX_SLOTS = 14  # (Warp takes these module-level ints as compile-time constants)
SLOT_NAMES = ("reflectance", "specular_reflectance", "specular_transmittance", "alpha_u", "alpha_v", "weight",
              "metallic", "anisotropic", "spec_tint", "sheen", "sheen_tint", "flatness", "clearcoat", "clearcoat_gloss")
# the pseudo-kind that a dispatch's kinds hold where some material has a textured parameter
TEXTURED = 100
# the pseudo-kind of a scene whose kernels build Mitsuba's tangent frame from dp/du (some
# material's roughness is anisotropic: engine/scene/frames.py); no dispatch reads it
ANISOTROPIC = 101


@wp.struct
class BsdfTable:
    kind: wp.array(dtype=wp.int32)
    diffuse_reflectance: wp.array(dtype=wp.vec3)      # diffuse 'reflectance'; plastics' base
    specular_reflectance: wp.array(dtype=wp.vec3)
    specular_transmittance: wp.array(dtype=wp.vec3)
    eta: wp.array(dtype=float)                        # dielectrics / plastics: int_ior / ext_ior
    conductor_eta: wp.array(dtype=wp.vec3)            # conductors: complex IOR (eta + i k), RGB
    conductor_k: wp.array(dtype=wp.vec3)
    distribution: wp.array(dtype=wp.int32)            # mf.BECKMANN / mf.GGX
    alpha_u: wp.array(dtype=float)                    # roughplastic: alpha_u = alpha_v = alpha
    alpha_v: wp.array(dtype=float)
    sample_visible: wp.array(dtype=wp.int32)
    nonlinear: wp.array(dtype=wp.int32)
    specular_sampling_weight: wp.array(dtype=float)
    fdr_int: wp.array(dtype=float)                    # plastic
    internal_reflectance: wp.array(dtype=float)       # roughplastic
    transmittance_offset: wp.array(dtype=wp.int32)    # roughplastic, principled: start in external_transmittance
    external_transmittance: wp.array(dtype=float)     # ROUGH_TRANSMITTANCE_RES per roughplastic, pr.SIZE
    #                                                   per principled (its parameters, pr.FIELDS order)
    children: wp.array(dtype=wp.vec2i)                # blendbsdf: the rows of its two nested BSDFs
    blend_weight: wp.array(dtype=float)               # blendbsdf: weight, clipped to [0, 1]
    tex_slot: wp.array(dtype=wp.int32)                # TEX_SLOTS per row: its texture (-1: the constant)
    tex_texels: wp.array(dtype=wp.vec3)               # the parameters' textures (engine/texture_lookup.py)
    tex_info: wp.array(dtype=wp.int32)
    tex_to_uv: wp.array(dtype=wp.float32)



@wp.func
def _diffuse(tab: BsdfTable, mat: int) -> pl.DiffuseParams:
    p = pl.DiffuseParams()
    p.reflectance = tab.diffuse_reflectance[mat]
    return p


@wp.func
def _conductor(tab: BsdfTable, mat: int) -> rc.ConductorParams:
    p = rc.ConductorParams()
    p.eta = tab.conductor_eta[mat]
    p.k = tab.conductor_k[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    return p


@wp.func
def _roughconductor(tab: BsdfTable, mat: int) -> rc.RoughConductorParams:
    p = rc.RoughConductorParams()
    p.eta = tab.conductor_eta[mat]
    p.k = tab.conductor_k[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.distribution = tab.distribution[mat]
    p.alpha_u = tab.alpha_u[mat]
    p.alpha_v = tab.alpha_v[mat]
    p.sample_visible = tab.sample_visible[mat]
    return p


@wp.func
def _dielectric(tab: BsdfTable, mat: int) -> rd.DielectricParams:
    p = rd.DielectricParams()
    p.eta = tab.eta[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.specular_transmittance = tab.specular_transmittance[mat]
    return p


@wp.func
def _roughdielectric(tab: BsdfTable, mat: int) -> rd.RoughDielectricParams:
    p = rd.RoughDielectricParams()
    p.eta = tab.eta[mat]
    p.distribution = tab.distribution[mat]
    p.alpha_u = tab.alpha_u[mat]
    p.alpha_v = tab.alpha_v[mat]
    p.sample_visible = tab.sample_visible[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.specular_transmittance = tab.specular_transmittance[mat]
    return p


@wp.func
def _plastic(tab: BsdfTable, mat: int) -> pl.PlasticParams:
    p = pl.PlasticParams()
    p.diffuse_reflectance = tab.diffuse_reflectance[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.eta = tab.eta[mat]
    p.nonlinear = tab.nonlinear[mat]
    p.specular_sampling_weight = tab.specular_sampling_weight[mat]
    p.fdr_int = tab.fdr_int[mat]
    return p


@wp.func
def _roughplastic(tab: BsdfTable, mat: int) -> pl.RoughPlasticParams:
    p = pl.RoughPlasticParams()
    p.diffuse_reflectance = tab.diffuse_reflectance[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.eta = tab.eta[mat]
    p.distribution = tab.distribution[mat]
    p.alpha = tab.alpha_u[mat]
    p.sample_visible = tab.sample_visible[mat]
    p.nonlinear = tab.nonlinear[mat]
    p.specular_sampling_weight = tab.specular_sampling_weight[mat]
    p.internal_reflectance = tab.internal_reflectance[mat]
    p.external_transmittance = tab.external_transmittance
    p.offset = tab.transmittance_offset[mat]
    return p


@wp.func
def _thindielectric(tab: BsdfTable, mat: int) -> td.ThinDielectricParams:
    p = td.ThinDielectricParams()
    p.eta = tab.eta[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.specular_transmittance = tab.specular_transmittance[mat]
    return p


@wp.func
def _principled(tab: BsdfTable, mat: int) -> pr.PrincipledParams:
    d = tab.external_transmittance
    o = tab.transmittance_offset[mat]
    p = pr.PrincipledParams()
    p.base_color = wp.vec3(d[o], d[o + 1], d[o + 2])
    p.roughness = d[o + 3]
    p.anisotropic = d[o + 4]
    p.metallic = d[o + 5]
    p.spec_trans = d[o + 6]
    p.spec_tint = d[o + 7]
    p.sheen = d[o + 8]
    p.sheen_tint = d[o + 9]
    p.flatness = d[o + 10]
    p.clearcoat = d[o + 11]
    p.clearcoat_gloss = d[o + 12]
    p.eta = d[o + 13]
    p.spec_srate = d[o + 14]
    p.clearcoat_srate = d[o + 15]
    p.diff_refl_srate = d[o + 16]
    return p


# ---------------------------------------------------------------------------------------------
# textured parameters

@wp.func
def param_texture(tab: BsdfTable, mat: int, slot: int) -> int:
    """The texture of material mat's parameter `slot` (-1: its constant)."""
    return tab.tex_slot[TEX_SLOTS * mat + slot]


@wp.func
def textured_rgb(tab: BsdfTable, mat: int, slot: int, uv: wp.vec2, value: wp.vec3) -> wp.vec3:
    """Material mat's parameter `slot` at uv: its texture's value there, or `value` (the table's)."""
    k = param_texture(tab, mat, slot)
    if k < 0:
        return value
    return texel_lookup(tab.tex_texels, tab.tex_info, tab.tex_to_uv, k, uv)


@wp.func
def textured_float(tab: BsdfTable, mat: int, slot: int, uv: wp.vec2, value: float) -> float:
    """textured_rgb of a float parameter (its texture's grey texels)."""
    k = param_texture(tab, mat, slot)
    if k < 0:
        return value
    return texel_lookup(tab.tex_texels, tab.tex_info, tab.tex_to_uv, k, uv)[0]


class Gatherers(NamedTuple):
    diffuse: object
    conductor: object
    roughconductor: object
    dielectric: object
    roughdielectric: object
    plastic: object
    roughplastic: object
    thindielectric: object
    principled: object
    blend_weight: object


@functools.cache
def gatherers(textured: bool) -> Gatherers:
    """Per kind, (tab, mat, uv) -> the kind's parameter struct; textured: with the textured
    parameters looked up at uv (compiled out where False)."""

    @wp.func
    def diffuse(tab: BsdfTable, mat: int, uv: wp.vec2) -> pl.DiffuseParams:
        p = _diffuse(tab, mat)
        if wp.static(textured):
            p.reflectance = textured_rgb(tab, mat, TEX_REFLECTANCE, uv, p.reflectance)
        return p

    @wp.func
    def conductor(tab: BsdfTable, mat: int, uv: wp.vec2) -> rc.ConductorParams:
        p = _conductor(tab, mat)
        if wp.static(textured):
            p.specular_reflectance = textured_rgb(tab, mat, TEX_SPECULAR, uv, p.specular_reflectance)
        return p

    @wp.func
    def roughconductor(tab: BsdfTable, mat: int, uv: wp.vec2) -> rc.RoughConductorParams:
        p = _roughconductor(tab, mat)
        if wp.static(textured):
            p.specular_reflectance = textured_rgb(tab, mat, TEX_SPECULAR, uv, p.specular_reflectance)
            p.alpha_u = textured_float(tab, mat, TEX_ALPHA_U, uv, p.alpha_u)
            p.alpha_v = textured_float(tab, mat, TEX_ALPHA_V, uv, p.alpha_v)
        return p

    @wp.func
    def dielectric(tab: BsdfTable, mat: int, uv: wp.vec2) -> rd.DielectricParams:
        p = _dielectric(tab, mat)
        if wp.static(textured):
            p.specular_reflectance = textured_rgb(tab, mat, TEX_SPECULAR, uv, p.specular_reflectance)
            p.specular_transmittance = textured_rgb(tab, mat, TEX_TRANSMITTANCE, uv, p.specular_transmittance)
        return p

    @wp.func
    def roughdielectric(tab: BsdfTable, mat: int, uv: wp.vec2) -> rd.RoughDielectricParams:
        p = _roughdielectric(tab, mat)
        if wp.static(textured):
            p.specular_reflectance = textured_rgb(tab, mat, TEX_SPECULAR, uv, p.specular_reflectance)
            p.specular_transmittance = textured_rgb(tab, mat, TEX_TRANSMITTANCE, uv, p.specular_transmittance)
            p.alpha_u = textured_float(tab, mat, TEX_ALPHA_U, uv, p.alpha_u)
            p.alpha_v = textured_float(tab, mat, TEX_ALPHA_V, uv, p.alpha_v)
        return p

    @wp.func
    def plastic(tab: BsdfTable, mat: int, uv: wp.vec2) -> pl.PlasticParams:
        p = _plastic(tab, mat)
        if wp.static(textured):
            p.diffuse_reflectance = textured_rgb(tab, mat, TEX_REFLECTANCE, uv, p.diffuse_reflectance)
            p.specular_reflectance = textured_rgb(tab, mat, TEX_SPECULAR, uv, p.specular_reflectance)
        return p

    @wp.func
    def roughplastic(tab: BsdfTable, mat: int, uv: wp.vec2) -> pl.RoughPlasticParams:
        p = _roughplastic(tab, mat)
        if wp.static(textured):
            p.diffuse_reflectance = textured_rgb(tab, mat, TEX_REFLECTANCE, uv, p.diffuse_reflectance)
            p.specular_reflectance = textured_rgb(tab, mat, TEX_SPECULAR, uv, p.specular_reflectance)
        return p

    @wp.func
    def thindielectric(tab: BsdfTable, mat: int, uv: wp.vec2) -> td.ThinDielectricParams:
        p = _thindielectric(tab, mat)
        if wp.static(textured):
            p.specular_reflectance = textured_rgb(tab, mat, TEX_SPECULAR, uv, p.specular_reflectance)
            p.specular_transmittance = textured_rgb(tab, mat, TEX_TRANSMITTANCE, uv, p.specular_transmittance)
        return p

    @wp.func
    def principled(tab: BsdfTable, mat: int, uv: wp.vec2) -> pr.PrincipledParams:
        p = _principled(tab, mat)
        if wp.static(textured):
            p.base_color = textured_rgb(tab, mat, TEX_REFLECTANCE, uv, p.base_color)
            p.roughness = textured_float(tab, mat, TEX_ALPHA_U, uv, p.roughness)
            p.metallic = textured_float(tab, mat, TEX_METALLIC, uv, p.metallic)
            p.anisotropic = textured_float(tab, mat, TEX_ANISOTROPIC, uv, p.anisotropic)
            p.spec_tint = textured_float(tab, mat, TEX_SPEC_TINT, uv, p.spec_tint)
            p.sheen = textured_float(tab, mat, TEX_SHEEN, uv, p.sheen)
            p.sheen_tint = textured_float(tab, mat, TEX_SHEEN_TINT, uv, p.sheen_tint)
            p.flatness = textured_float(tab, mat, TEX_FLATNESS, uv, p.flatness)
            p.clearcoat = textured_float(tab, mat, TEX_CLEARCOAT, uv, p.clearcoat)
            p.clearcoat_gloss = textured_float(tab, mat, TEX_CLEARCOAT_GLOSS, uv, p.clearcoat_gloss)
        return p

    @wp.func
    def blend_weight(tab: BsdfTable, mat: int, uv: wp.vec2) -> float:
        """A blendbsdf's weight (its texture's clipped to [0, 1], as Mitsuba's blendbsdf clips it)."""
        w = tab.blend_weight[mat]
        if wp.static(textured):
            if param_texture(tab, mat, TEX_WEIGHT) >= 0:
                w = wp.clamp(textured_float(tab, mat, TEX_WEIGHT, uv, w), 0.0, 1.0)
        return w

    return Gatherers(diffuse, conductor, roughconductor, dielectric, roughdielectric, plastic, roughplastic,
                     thindielectric, principled, blend_weight)
